"""The experiments: ``crazympc study``, ``crazympc robustness`` and ``crazympc bench``.

Lowest first, each importing only those before it: :mod:`.reporting` (report tables, CSV cells,
embedded figures, the robustness summary as a file), :mod:`.bench` and :mod:`.bench_report`,
:mod:`.study` (a package), :mod:`.robustness` (a package; it refreshes a study's report, the study
never imports it).
"""
