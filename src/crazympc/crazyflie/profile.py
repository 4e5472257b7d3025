"""Vehicle profiles: one vehicle's calibration and identified parameters, as TOML.

``crazympc calibrate`` writes a profile with the vehicle's hover command
(:mod:`crazympc.crazyflie.calibration`), ``crazympc identify`` extends it with the identified thrust
scale, motor lag, drag, inertia scale and latency (:mod:`crazympc.crazyflie.identify`). ``fly`` reads
it for its thrust map (:func:`find_profile`: by name, path or the vehicle's URI); ``simulate`` and
``crazympc robustness`` build their plant from it (:func:`plant_overrides`).

A profile file lives in ``~/.config/crazympc/vehicles/<name>.toml``
(``$XDG_CONFIG_HOME/crazympc/vehicles`` when set) unless a path is given.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crazympc.errors import ConfigError
from crazympc.params import QuadParams, load_params
from crazympc.setpoint import THRUST_COMMAND_MAX, THRUST_COMMAND_MIN, ThrustMap

__all__ = [
    "PROFILE_VERSION",
    "VehicleProfile",
    "default_profile_dir",
    "find_profile",
    "plant_overrides",
    "profile_name",
]

PROFILE_VERSION = 1

#: The fields ``crazympc identify`` writes (each with its standard deviation ``*_std``).
IDENTIFIED = tuple(
    f"{n}{suffix}"
    for n in ("thrust_scale", "motor_time_constant", "drag_xy", "drag_z", "inertia_scale", "latency")
    for suffix in ("", "_std")
)
_POSITIVE = ("thrust_scale", "inertia_scale")


def default_profile_dir() -> Path:
    """``$XDG_CONFIG_HOME/crazympc/vehicles`` or ``~/.config/crazympc/vehicles``."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "crazympc" / "vehicles"


def profile_name(uri: str) -> str:
    """A file-name-safe profile name of a URI: ``udp://127.0.0.1:19850`` -> ``udp-127.0.0.1-19850``,
    ``radio://0/80/2M/E7E7E7E7E7`` -> ``radio-0-80-2M-E7E7E7E7E7``."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", uri.strip()).strip("-.")
    if not name:
        raise ConfigError(f"cannot derive a vehicle name from the URI {uri!r}")
    return name


@dataclass(frozen=True)
class VehicleProfile:
    """One vehicle's calibration.

    Attributes:
        name: Profile name (the file stem).
        uri: The URI it was calibrated at.
        hover_command: Base thrust command that holds the vehicle in hover.
        command_std: Standard deviation of the averaged commands.
        samples: Number of commands averaged.
        height: Calibration hover height, m.
        model_set: The parameter set of the model used during calibration (for the record).
        model_mass: Its mass, kg (for the record; the flight uses its own model's mass).
        guess_map: The thrust map the calibration started from.
        calibrated_utc: When.
        thrust_scale, motor_time_constant, drag_xy, drag_z: Identified by ``crazympc identify``
            (:mod:`crazympc.crazyflie.identify`; ``None``: not identified): the force per command over
            the mass relative to the flight's map over the model's mass, the rotors' first-order lag (s),
            linear drag (N/(m/s)); a parameter the logs did not excite holds its prior value and is named
            in ``not_excited``. Each ``*_std`` is its standard deviation.
        inertia_scale: The vehicle's inertia over its mass relative to the model's (``J/m`` over
            ``J0/m0``, the three axes alike), from attitude steps
            (:mod:`crazympc.crazyflie.identify_attitude`): the inertia scale of a plant that keeps the
            model's mass and scales its thrust coefficient by the thrust scale.
        latency: One-way delay of setpoints and of state samples (half the identified round trip), s.
        identified_utc, identified_from: When, and the logs' file names.
    """

    name: str
    uri: str
    hover_command: float
    command_std: float = 0.0
    samples: int = 0
    height: float = 0.0
    model_set: str = ""
    model_mass: float = 0.0
    guess_map: str = ""
    calibrated_utc: str = ""
    thrust_scale: float | None = None
    thrust_scale_std: float | None = None
    motor_time_constant: float | None = None
    motor_time_constant_std: float | None = None
    drag_xy: float | None = None
    drag_xy_std: float | None = None
    drag_z: float | None = None
    drag_z_std: float | None = None
    inertia_scale: float | None = None
    inertia_scale_std: float | None = None
    latency: float | None = None
    latency_std: float | None = None
    not_excited: tuple[str, ...] = ()
    identified_utc: str = ""
    identified_from: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        hc = self.hover_command
        if (
            isinstance(hc, bool)
            or not isinstance(hc, (int, float))
            or not math.isfinite(hc)
            or not (THRUST_COMMAND_MIN <= hc <= THRUST_COMMAND_MAX)
        ):
            raise ConfigError(
                f"vehicle profile {self.name!r}: hover_command = {hc!r} must be in "
                f"[{THRUST_COMMAND_MIN}, {THRUST_COMMAND_MAX}]"
            )

        for key in ("not_excited", "identified_from"):
            value = getattr(self, key)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"vehicle profile {self.name!r}: {key} = {value!r} must be a list of names")
            object.__setattr__(self, key, tuple(value))
        for key in IDENTIFIED:
            value = getattr(self, key)
            ok = value is None or (not isinstance(value, bool) and isinstance(value, (int, float)) and value == value)
            ok = ok and (value is None or math.isfinite(value) or key.endswith("_std"))
            if not ok or (key in _POSITIVE and value is not None and value <= 0):
                what = "a positive number" if key in _POSITIVE else "a number"
                raise ConfigError(f"vehicle profile {self.name!r}: {key} = {value!r} must be {what}")

    def to_dict(self) -> dict[str, Any]:
        return {"version": PROFILE_VERSION, **dataclasses.asdict(self)}

    def with_values(self, **changes: Any) -> VehicleProfile:
        """A copy with some fields changed (validated)."""
        try:
            return dataclasses.replace(self, **changes)
        except TypeError as exc:
            raise ConfigError(f"vehicle profile {self.name!r}: {exc}") from None

    def to_toml(self) -> str:
        """TOML text; fields that are ``None`` (not identified) are left out, lists become arrays."""
        lines = ["# crazympc vehicle profile: written by `crazympc calibrate` / `crazympc identify`", ""]
        for key, value in self.to_dict().items():
            if value is None:
                continue
            if isinstance(value, (list, tuple)):
                lines.append(f"{key} = {json.dumps(list(value))}")
            elif isinstance(value, str):
                lines.append(f"{key} = {json.dumps(value)}")
            elif isinstance(value, bool):
                lines.append(f"{key} = {'true' if value else 'false'}")
            else:
                lines.append(f"{key} = {value!r}")
        return "\n".join(lines) + "\n"

    def save(self, folder: str | Path | None = None) -> Path:
        """Write ``<folder>/<name>.toml`` atomically; returns the path.

        Raises:
            ConfigError: the folder cannot be written.
        """
        d = Path(folder) if folder is not None else default_profile_dir()
        path = d / f"{self.name}.toml"
        tmp = path.with_suffix(".toml.tmp")
        try:
            d.mkdir(parents=True, exist_ok=True)
            tmp.write_text(self.to_toml(), encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            raise ConfigError(f"vehicle profile {str(path)!r} cannot be written: {exc.strerror}") from None
        return path

    @classmethod
    def from_dict(cls, data: dict[str, Any], origin: str = "<dict>") -> VehicleProfile:
        """Validate and build a profile.

        Raises:
            ConfigError: missing or unknown keys, wrong types.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        body = {k: v for k, v in data.items() if k != "version"}
        unknown = sorted(set(body) - known)
        if unknown:
            raise ConfigError(f"{origin}: unknown key(s) {unknown}; allowed: {sorted(known)}")
        for key in ("name", "uri", "hover_command"):
            if key not in body:
                raise ConfigError(f"{origin}: missing key {key!r}")
        try:
            return cls(**body)
        except TypeError as exc:
            raise ConfigError(f"{origin}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> VehicleProfile:
        """Read a profile file.

        Raises:
            ConfigError: unreadable, not TOML, or invalid.
        """
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"vehicle profile {str(p)!r} cannot be read: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"vehicle profile {str(p)!r} is not valid TOML: {exc}") from None
        return cls.from_dict(data, str(p))


def find_profile(
    uri: str | None = None,
    profile: str | Path | None = None,
    folder: str | Path | None = None,
    required: bool = False,
) -> VehicleProfile | None:
    """The vehicle profile to fly with.

    Args:
        uri: The vehicle's URI: its derived name is looked up when ``profile`` is not given.
        profile: A profile file path (``*.toml`` or an existing file) or a profile name in ``folder``.
        folder: The profile folder (default :func:`default_profile_dir`).
        required: Raise instead of returning ``None`` when there is none.

    Raises:
        ConfigError: a named or required profile that does not exist, or an invalid one.
    """
    d = Path(folder) if folder is not None else default_profile_dir()
    if profile is not None:
        p = Path(profile)
        if p.suffix == ".toml" or p.exists():
            if not p.exists():
                raise ConfigError(f"vehicle profile {str(p)!r} does not exist")
            return VehicleProfile.load(p)
        path = d / f"{profile}.toml"
        if not path.exists():
            raise ConfigError(f"no vehicle profile named {str(profile)!r} in {str(d)!r}")
        return VehicleProfile.load(path)
    if uri is None:
        if required:
            raise ConfigError("no vehicle profile given")
        return None
    path = d / f"{profile_name(uri)}.toml"
    if path.exists():
        return VehicleProfile.load(path)
    if required:
        raise ConfigError(f"no vehicle profile for {uri!r} at {str(path)!r}: run `crazympc calibrate {uri}` first")
    return None


def plant_overrides(profile: VehicleProfile, params: QuadParams, reference: ThrustMap | None = None) -> tuple[str, ...]:
    """The ``[plant]`` settings (``--set`` strings) of a simulated vehicle built from ``profile``, for a
    run whose model is ``params``: the plant keeps the model's mass and gets

    * ``thrust_scale``: the profile's force per command over mass relative to ``reference`` (the map
      the simulation's firmware and setpoint conversion use, ``fw_2025_09`` by default) over the
      model's mass, from the profile's hover command, ``reference.hover_command_for(m, g) /
      hover_command`` (the same number as the identified ``thrust_scale`` when the identified log was
      flown on ``reference``, whatever map it was flown on otherwise: a linear map changes only the
      command of the same hover);
    * ``motor_tau`` = ``motor_time_constant``, ``inertia_scale`` (converted to ``params`` when the
      profile's model set is another one: ``s J0/m0`` is kept), ``drag`` = ``(drag_xy, drag_xy,
      drag_z)`` (a negative estimate, within its noise of zero, as 0), each only when identified.

    Raises:
        ConfigError: the profile's model set cannot be loaded.
    """
    ref = reference if reference is not None else ThrustMap()
    k = ref.hover_command_for(params.mass, params.gravity) / profile.hover_command
    out = ["plant.mass_scale=1.0", f"plant.thrust_scale={k!r}"]
    if profile.motor_time_constant is not None:
        out.append(f"plant.motor_tau={float(profile.motor_time_constant)!r}")
    if profile.inertia_scale is not None:
        s = float(profile.inertia_scale)
        if profile.model_set and profile.model_set != params.name:
            base = load_params(profile.model_set)
            s *= (base.inertia_xx / base.mass) / (params.inertia_xx / params.mass) * params.arm_length / base.arm_length
        out.append(f"plant.inertia_scale={s!r}")
    if profile.drag_xy is not None and profile.drag_z is not None:
        dxy, dz = max(float(profile.drag_xy), 0.0), max(float(profile.drag_z), 0.0)
        out.append(f"plant.drag=[{dxy!r}, {dxy!r}, {dz!r}]")
    return tuple(out)
