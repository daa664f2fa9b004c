"""Building the FMU (``brachiation-cosim build-fmu``), the cache, the ``simulate`` command, and
the agreement of the FMU's C header, C names and modelDescription.xml (one contract)."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from brachiation_cosim import cli
from brachiation_cosim import fmu as fmu_module
from brachiation_cosim.errors import FMUError

SOURCE_DIR = fmu_module.FMU_SOURCE_DIR

#: The issue's interface table: name -> (causality, unit, start or None).
CONTRACT = {
    "m1": ("parameter", "kg", 1.0),
    "m2": ("parameter", "kg", 2.0),
    "m3": ("parameter", "kg", 1.0),
    "l": ("parameter", "m", 0.5),
    "g": ("parameter", "m/s2", 9.81),
    "fv1": ("parameter", "N.m.s/rad", 0.01),
    "fv2": ("parameter", "N.m.s/rad", 0.01),
    "fv3": ("parameter", "N.m.s/rad", 0.01),
    "tau_max": ("parameter", "N.m", 30.0),
    "u": ("input", "N.m", 0.0),
    "theta1": ("output", "rad", -3.141592653589793),
    "theta2": ("output", "rad", 0.0),
    "theta3": ("output", "rad", 0.0),
    "omega1": ("output", "rad/s", 0.0),
    "omega2": ("output", "rad/s", 0.0),
    "omega3": ("output", "rad/s", 0.0),
    "x_ee": ("output", "m", None),
    "y_ee": ("output", "m", None),
    "energy": ("output", "J", None),
    "u_applied": ("output", "N.m", None),
    "x_pivot": ("output", "m", None),
    "impact_loss_J": ("output", "J", None),
}


def _variables() -> dict[str, dict]:
    root = ET.parse(SOURCE_DIR / "modelDescription.xml").getroot()
    types = {t.get("name"): t[0].get("unit") for t in list(root.find("TypeDefinitions"))}
    out = {}
    for sv in root.find("ModelVariables"):
        typ = sv[0]
        unit = typ.get("unit") or types.get(typ.get("declaredType"))
        out[sv.get("name")] = {
            "vr": int(sv.get("valueReference")),
            "causality": sv.get("causality"),
            "unit": unit,
            "start": typ.get("start"),
            "type": typ.tag,
            "description": sv.get("description"),
        }
    return out


def test_interface_matches_the_issue_table():
    variables = _variables()
    for name, (causality, unit, start) in CONTRACT.items():
        v = variables[name]
        assert (v["causality"], v["unit"]) == (causality, unit), name
        if start is not None:
            assert float(v["start"]) == start, name
    for name in ("grasp_count", "support_arm"):
        assert variables[name]["type"] == "Integer" and variables[name]["causality"] == "output"
    assert variables["grip"]["type"] == "Boolean" and variables["grip"]["start"] == "false"
    for name, v in variables.items():
        assert v["description"], f"{name} has no description"
        if v["type"] == "Real":
            assert v["unit"], f"{name} has no unit"


GENERATED_DIR = SOURCE_DIR / "generated"


def _header_value_references() -> dict[str, int]:
    text = (GENERATED_DIR / "model_variables.h").read_text()
    enum = re.search(r"typedef enum \{(.*?)\} ValueReference;", text, re.S).group(1)
    return {m[1]: int(m[2]) for m in re.finditer(r"\bVR_(\w+)\s*=\s*(\d+)", enum)}


def test_c_value_references_and_names_match_the_model_description():
    variables = _variables()
    header = _header_value_references()
    special = {"IMPACT_LOSS": "impact_loss_J"}
    for enumerator, vr in header.items():
        name = special.get(enumerator) or re.sub(r"^DER_(\w+)$", r"der(\1)", enumerator).lower()
        assert variables[name]["vr"] == vr, enumerator
    assert len(header) == len(variables)
    # the names the C code uses in its messages (the variable table), in value-reference order
    table = re.search(r"model_variables\[MODEL_VARIABLE_COUNT\] = \{(.*?)\};",
                      (GENERATED_DIR / "model_variables.c").read_text(), re.S)
    rows = re.findall(r'\{VR_\w+, "([^"]+)", (MODEL_\w+),', table.group(1))
    c_names = [name for name, kind in rows if kind == "MODEL_REAL"]
    reals = sorted((v["vr"], n) for n, v in variables.items() if v["type"] == "Real")
    assert c_names == [n for _, n in reals]
    # the glue switches on no value reference: it looks variables up in the table
    for name in ("fmi2_glue.c", "fmi3_glue.c", "glue_common.c", "glue_common.h"):
        assert "VR_" not in (SOURCE_DIR / name).read_text(), name


def test_c_defaults_match_the_model_description():
    text = (GENERATED_DIR / "model_variables.h").read_text()
    defaults = {m[1]: float(m[2]) for m in re.finditer(r"#define START_(\w+) ([\d.e+-]+)", text)}
    variables = _variables()
    assert defaults
    for macro, value in defaults.items():
        name = macro.lower()
        start = variables[name]["start"]
        expected = {"false": 0.0, "true": 1.0}.get(start)
        assert (float(start) if expected is None else expected) == value, macro
    guid = re.search(r'MODEL_GUID "(\{[^}]+\})"', text).group(1)
    root = ET.parse(SOURCE_DIR / "modelDescription.xml").getroot()
    assert root.get("guid") == guid


def test_source_files_listed_in_the_model_description_are_packaged(fmu_path):
    root = ET.parse(SOURCE_DIR / "modelDescription.xml").getroot()
    for interface in ("ModelExchange", "CoSimulation"):
        listed = [f.get("name") for f in root.find(interface).find("SourceFiles")]
        assert sorted(listed) == sorted(n for n in fmu_module.source_files() if n.endswith(".c"))
    with zipfile.ZipFile(fmu_path) as zf:
        names = set(zf.namelist())
    assert "modelDescription.xml" in names
    assert "binaries/linux64/BrachiationRobot.so" in names
    assert {f"sources/{n}" for n in fmu_module.source_files()} <= names


def test_the_archive_carries_its_documentation(fmu_path):
    """FMI 2.0: documentation/index.html is the entry point of the FMU's documentation."""
    with zipfile.ZipFile(fmu_path) as zf:
        page = zf.read("documentation/index.html").decode("utf-8")
    assert page.startswith("<!DOCTYPE html>") and "BrachiationRobot FMU" in page
    assert "Directional derivatives" in page
    assert "&lt;hash of the sources&gt;" in page  # the README's text, escaped


def test_missing_compiler_is_a_clear_error(tmp_path):
    with pytest.raises(FMUError, match="not-a-compiler.*not found"):
        fmu_module.build_fmu(tmp_path / "x.fmu", compiler="not-a-compiler")


def test_failing_compiler_names_the_command(tmp_path):
    with pytest.raises(FMUError, match=r"compiling the FMU failed \(exit 1\): false -std=c99"):
        fmu_module.build_fmu(tmp_path / "x.fmu", compiler="false")
    assert not (tmp_path / "x.fmu").exists()


def test_default_fmu_path_builds_once_into_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("BRACHIATION_FMU", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    first = fmu_module.default_fmu_path()
    assert first.parent == tmp_path / "brachiation-cosim"
    assert fmu_module.sources_hash() in first.name
    stamp = first.stat().st_mtime_ns
    assert fmu_module.default_fmu_path() == first
    assert first.stat().st_mtime_ns == stamp  # not rebuilt


def test_default_fmu_path_honours_the_environment(fmu_path, tmp_path, monkeypatch):
    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    assert fmu_module.default_fmu_path() == fmu_path
    monkeypatch.setenv("BRACHIATION_FMU", str(tmp_path / "missing.fmu"))
    with pytest.raises(FMUError, match="missing.fmu"):
        fmu_module.default_fmu_path()


def test_build_fmu_command(tmp_path, capsys):
    out = tmp_path / "sub" / "Robot.fmu"
    assert cli.main(["build-fmu", "-o", str(out)]) == 0
    assert out.is_file() and "FMI 2.0 ME+CS" in capsys.readouterr().out
    with zipfile.ZipFile(out) as zf:  # the default stays FMI 2.0
        assert 'fmiVersion="2.0"' in zf.read("modelDescription.xml").decode()


def test_build_fmu_command_for_fmi3(tmp_path, capsys):
    out = tmp_path / "Robot3.fmu"
    assert cli.main(["build-fmu", "--fmi-version", "3", "-o", str(out)]) == 0
    assert "FMI 3.0 ME+CS" in capsys.readouterr().out
    with zipfile.ZipFile(out) as zf:
        assert zf.read("modelDescription.xml") == (SOURCE_DIR / "modelDescription_fmi3.xml"
                                                   ).read_bytes()  # fmt: skip
        listed = ET.fromstring(zf.read("sources/buildDescription.xml")).iter("SourceFile")
        assert [f.get("name") for f in listed] == list(fmu_module.fmu_c_sources(3))
        assert {f"sources/{n}" for n in fmu_module.source_files(fmi_version=3)} <= set(
            zf.namelist()
        )
    with pytest.raises(SystemExit):  # argparse: only 2 or 3
        cli.main(["build-fmu", "--fmi-version", "4", "-o", str(out)])
    with pytest.raises(FMUError, match="fmi_version: must be 2 or 3, got 1"):
        fmu_module.build_fmu(out, fmi_version=1)


def test_default_fmu_path_of_fmi3_has_its_own_cache_and_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("BRACHIATION_FMU3", raising=False)
    path = fmu_module.default_fmu_path(3)
    assert path.name == f"BrachiationRobot-fmi3-{fmu_module.sources_hash(3)}.fmu"
    assert fmu_module.sources_hash(3) != fmu_module.sources_hash(2)
    monkeypatch.setenv("BRACHIATION_FMU3", str(tmp_path / "missing.fmu"))
    with pytest.raises(FMUError, match="BRACHIATION_FMU3=.* does not name an existing file"):
        fmu_module.default_fmu_path(3)


def test_simulate_command_prints_a_summary_and_writes_csv(fmu_path, tmp_path, capsys):
    csv = tmp_path / "swing.csv"
    argv = ["simulate", "--fmu", str(fmu_path), "--stop-time", "0.5", "--out", str(csv)]
    assert cli.main(argv + ["--start-values", "fv1=0", "fv2=0", "fv3=0"]) == 0
    out = capsys.readouterr().out
    assert "final angles" in out and "free gripper" in out and "energy" in out
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("time,theta1") and len(lines) == 52


@pytest.mark.parametrize(
    ("values", "culprit"),
    [(["m1=-1"], "m1 must be positive"), (["foo=1"], "'foo' is not settable"),
     (["theta1"], "'theta1': expected NAME=VALUE"), (["l=abc"], "l: 'abc' is not a number")],
)
def test_simulate_command_rejects_bad_start_values(fmu_path, capsys, values, culprit):
    argv = ["simulate", "--fmu", str(fmu_path), "--stop-time", "0.1", "--start-values", *values]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert culprit in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_simulate_command_model_exchange(fmu_path, capsys, tmp_path):
    argv = ["simulate", "--fmu", str(fmu_path), "--stop-time", "0.2", "--interface", "me"]
    assert cli.main(argv) == 0
    assert "ME" in capsys.readouterr().out
    # Over 2 s the swing has events; the summary says why their times appear twice.
    csv = tmp_path / "me.csv"
    assert cli.main([*argv[:4], "2", "--interface", "me", "--out", str(csv)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("events:"))
    times = np.loadtxt(csv, delimiter=",", skiprows=1)[:, 0]
    repeated = int(np.count_nonzero(np.diff(times) == 0.0))
    assert repeated > 0 and line.split()[1].rstrip(",") == str(repeated)
    assert "two rows of the same time" in line
