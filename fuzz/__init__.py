"""Fuzzing of the BrachiationRobot FMU's FMI 2.0 API (see docs/fuzzing.md).

``fmi2lib``: builds of the FMU's shared library (normal, ASan+UBSan, coverage) and a raw
ctypes binding that can pass hostile arguments; ``fmi2_machine``: the Hypothesis state
machine and the campaign runner; ``atheris_fmu``: the coverage-guided fuzzer of the parsers.
"""
