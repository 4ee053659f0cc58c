"""The real-time loop benchmark suite of qpmpc: ``python -m bench [--quick]`` (or ``qpmpc bench``).

One module per job: :mod:`bench.machine` (what was measured on), :mod:`bench.stats` (medians,
percentiles, interleaving), :mod:`bench.plain_osqp` (the OSQP loop a competent user writes for
the QP of ``mpc``), :mod:`bench.plain_nmpc` (a straightforward CasADi + IPOPT NMPC on the problem
of ``nmpc``), :mod:`bench.closed_loop` (controllers stepped in turns on their own closed loops),
the cases (:mod:`bench.case_controllers`, :mod:`bench.case_horizon`, :mod:`bench.case_loop`,
:mod:`bench.case_backends`, :mod:`bench.case_startup`, :mod:`bench.case_instructions` with
:mod:`bench.callgrind` and the script ``bench/instr_python_step.py``), :mod:`bench.targets`,
:mod:`bench.summary` (markdown) and :mod:`bench.plots` (PNG). The older single-purpose scripts
(``bench_step.py``, ``bench_loop.py``, ``bench_nmpc.py``) still run on their own.
"""
