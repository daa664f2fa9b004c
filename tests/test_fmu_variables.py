"""The single source of the FMU's variables (``brachiation_cosim/fmu_variables.py``), the files
generated from it, and the split of the FMI glue from the model."""

from __future__ import annotations

import re

from brachiation_cosim import fmu_codegen
from brachiation_cosim import fmu_variables as fv
from brachiation_cosim.fmu import FMU_SOURCE_DIR


def test_names_and_value_references_are_unique():
    names = [v.name for v in fv.VARIABLES]
    vrs = [v.vr for v in fv.VARIABLES]
    assert len(set(names)) == len(names) and len(set(vrs)) == len(vrs)
    assert len({v.enumerator for v in fv.VARIABLES}) == len(names)
    for v in fv.VARIABLES:
        assert v.type in ("Real", "Integer", "Boolean"), v.name
        if v.type == "Real":
            assert fv.unit_of(v), v.name
        if v.derivative_of:
            assert fv.variable(v.derivative_of).initial == "exact", v.name


def test_model_structure_names_variables():
    tables = (fv.OUTPUT_DEPENDENCIES, fv.DERIVATIVE_DEPENDENCIES, fv.INITIAL_UNKNOWN_DEPENDENCIES)
    for table in tables:
        for unknown, (dependencies, _) in table.items():
            fv.variable(unknown)
            for name in dependencies:
                fv.variable(name)
    outputs = {v.name for v in fv.VARIABLES if v.causality == "output"}
    assert set(fv.OUTPUT_DEPENDENCIES) == outputs


def test_generated_interface_files_are_up_to_date():
    for path, text in fmu_codegen.generated_fmu_files().items():
        assert path.read_text() == text, (
            f"{path.name} is stale: run python -m brachiation_cosim.codegen"
        )


def test_the_built_fmu_has_the_table_s_value_references(fmu_path, fmu_vr):
    from fmpy import read_model_description

    assert fmu_vr == fv.VALUE_REFERENCES
    md = read_model_description(str(fmu_path))
    outputs = [v.name for v in md.modelVariables if v.type == "Real" and v.causality == "output"]
    assert outputs == list(fv.REAL_OUTPUT_NAMES)


def test_the_glue_knows_no_variable_and_names_each_function_once():
    glue = (FMU_SOURCE_DIR / "fmi2_glue.c").read_text()
    assert "VR_" not in glue and "ModelData data" in glue
    # every function's name comes from the FMI2_FUNCTIONS table, never a literal
    assert not re.findall(r'"fmi2[A-Z]\w*:', glue)
    table = set(re.findall(r"^\s*X\((\w+), FOR_", glue, re.M))
    defined = set(re.findall(r"^fmi2Status fmi2(\w+)\(fmi2Component", glue, re.M))
    assert defined and defined <= table


def test_the_master_reads_variables_of_the_table():
    """The names the co-simulation master and the analysis read from the FMU are the table's
    (they take the value references from the FMU they load, which may be another build)."""
    from brachiation_cosim import cosim
    from brachiation_cosim.analysis import linearizations

    names = set(fv.VALUE_REFERENCES)
    assert set(cosim._REAL_OUTPUTS) <= set(fv.REAL_OUTPUT_NAMES)
    assert set(cosim._INTEGER_OUTPUTS) <= names and {"u", "grip"} <= names
    assert set(linearizations.PARAMETER_NAMES) <= {
        v.name for v in fv.VARIABLES if v.causality == "parameter"
    }
