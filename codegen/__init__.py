"""Package data of :mod:`qpmpc.codegen`: this folder installs as ``qpmpc._codegen_data``."""
