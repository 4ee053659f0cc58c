"""Running: closed-loop simulation, the fixed-rate loop with its timing budget, scenarios,
the controller/plant registries, reports and plots, the paper's figures, animations and
robustness campaigns.

May import: every subpackage except :mod:`qpmpc.cli`.
"""
