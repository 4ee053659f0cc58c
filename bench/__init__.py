"""The real-time loop benchmark suite of qpmpc: ``python -m bench [--quick]`` (or ``qpmpc bench``).

One module per job: :mod:`bench.machine` (what was measured on), :mod:`bench.stats` (medians,
percentiles, interleaving), :mod:`bench.plain_osqp` (the baseline a user writes first),
:mod:`bench.closed_loop` (controllers stepped in turns on their own closed loops), the cases
(:mod:`bench.case_controllers`, :mod:`bench.case_horizon`, :mod:`bench.case_loop`,
:mod:`bench.case_backends`, :mod:`bench.case_startup`), :mod:`bench.targets`,
:mod:`bench.summary` (markdown) and :mod:`bench.plots` (PNG). The older single-purpose scripts
(``bench_step.py``, ``bench_loop.py``, ``bench_nmpc.py``) still run on their own.
"""
