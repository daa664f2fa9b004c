"""Build ``BrachiationRobot.fmu`` (FMI 2.0 or 3.0, Model Exchange and Co-Simulation) from
``fmu/``.

The FMU is hand-written C99 (``fmu/*.c``) on top of the generated equations
(``fmu/generated/robot_equations.c``), compiled with gcc (warnings are errors) against the FMI
headers that fmpy ships. Both versions are built from the same model sources; only the glue
(``fmi2_glue.c`` or ``fmi3_glue.c``) and the model description differ. The archive carries its
sources (flat, under ``sources/``) so that another tool can rebuild the binary, e.g. with
``fmpy.build.build_platform_binary``.

Sub-command ``brachiation-cosim build-fmu -o PATH [--fmi-version 3]``. Other commands call
:func:`default_fmu_path`, which builds on first use into a cache keyed by a hash of the
sources (or uses the prebuilt FMU named by the environment variable ``BRACHIATION_FMU``, or
``BRACHIATION_FMU3`` for FMI 3.0).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

from .errors import FMUError
from .fmu_variables import MODEL_IDENTIFIER

__all__ = [
    "MODEL_IDENTIFIER",
    "FMU_SOURCE_DIR",
    "COMPILE_FLAGS",
    "FMI_VERSIONS",
    "FMU_C_SOURCES",
    "MODEL_DESCRIPTIONS",
    "fmu_c_sources",
    "check_fmi_version",
    "source_files",
    "fmi_include_dir",
    "build_fmu",
    "default_fmu_path",
    "recording_callbacks",
    "recording_log_message",
    "configure_parser",
    "command",
]


def recording_callbacks(errors: list[str]):  # noqa: ANN201 - fmpy's ctypes struct
    """fmi2CallbackFunctions whose logger keeps the FMU's error messages in ``errors``.

    Messages with fmi2Error or fmi2Fatal name the culprit; the caller passes the last one on
    as a one-line error. Other messages (warnings, with logging on) go to stderr, never into
    a command's summary on stdout. Keep the returned object alive as long as the instance:
    the FMU calls back into it.
    """
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    def logger(component, instance_name, status, category, message) -> None:  # noqa: ANN001
        # the FMU escapes '%' for printf-style loggers; this one does not format
        text = message.decode("utf-8", "replace").replace("%%", "%")
        if status >= 3:  # fmi2Error, fmi2Fatal
            errors.append(text)
        else:
            print(f"FMU {instance_name.decode('utf-8', 'replace')}: {text}", file=sys.stderr)

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return callbacks


def recording_log_message(errors: list[str]):  # noqa: ANN201 - a Python callback for fmpy
    """FMI 3.0's logMessage callback that keeps the FMU's error messages in ``errors``.

    The counterpart of :func:`recording_callbacks` for ``fmpy.fmi3.FMU3Slave.instantiate
    (logMessage=...)`` (fmpy wraps it and keeps the wrapper alive with the instance): messages
    with fmi3Error or fmi3Fatal go into ``errors``, others to stderr. FMI 3.0 passes the
    message as it is (no printf format).
    """

    def log_message(environment, status, category, message) -> None:  # noqa: ANN001
        text = message.decode("utf-8", "replace")
        if status >= 3:  # fmi3Error, fmi3Fatal
            errors.append(text)
        else:
            print(f"FMU plant: {text}", file=sys.stderr)

    return log_message


_PACKAGE_DIR = Path(__file__).resolve().parent


def _find_source_dir() -> Path:
    """``fmu/`` of a checkout, else a copy installed with the package (``fmu_sources/``)."""
    for candidate in (_PACKAGE_DIR.parent / "fmu", _PACKAGE_DIR / "fmu_sources"):
        if (candidate / "modelDescription.xml").is_file():
            return candidate
    return _PACKAGE_DIR.parent / "fmu"


#: Directory with modelDescription.xml and the C sources.
FMU_SOURCE_DIR = _find_source_dir()

#: gcc flags: strict C99, all warnings as errors, position-independent shared object that
#: exports only the fmi2 (fmi3) functions (``-fvisibility=hidden``; fmi2Functions.h and
#: fmi3Functions.h mark those visible), so the FMU's internal functions can neither clash with
#: nor be interposed by another library's symbols of the same name in the importing process.
COMPILE_FLAGS = (
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-O2",
    "-fPIC",
    "-fvisibility=hidden",
    "-shared",
)

#: The FMI versions the same sources build: 2 (FMI 2.0) and 3 (FMI 3.0).
FMI_VERSIONS = (2, 3)

#: Hand-written sources (in fmu/) and generated ones (in fmu/generated/): the glue of each FMI
#: version, and what both versions share.
_GLUE = {2: "fmi2_glue.c", 3: "fmi3_glue.c"}
_C_SHARED = ("glue_common.c", "model.c", "integrator.c")
_HEADERS = ("config.h", "model.h", "integrator.h", "glue_common.h")
_GENERATED_C = ("robot_equations.c", "model_variables.c")
_GENERATED_H = ("robot_equations.h", "model_variables.h")

#: The model description of each FMI version, in ``fmu/`` (``modelDescription.xml`` in the
#: archive).
MODEL_DESCRIPTIONS = {2: "modelDescription.xml", 3: "modelDescription_fmi3.xml"}


def check_fmi_version(fmi_version: object, where: str = "fmi_version") -> int:
    """The FMI version as an int (2 or 3).

    Parameters
    ----------
    fmi_version : object
        What was asked for (2, 3, or their strings).
    where : str
        The key or option it came from, for the message.

    Returns
    -------
    int
        2 or 3.

    Raises
    ------
    FMUError
        One line naming ``where`` for anything else.
    """
    if isinstance(fmi_version, bool) or str(fmi_version) not in {str(v) for v in FMI_VERSIONS}:
        raise FMUError(f"{where}: must be 2 or 3, got {fmi_version!r}")
    return int(str(fmi_version))


def fmu_c_sources(fmi_version: int = 2) -> tuple[str, ...]:
    """The C files of the FMU of an FMI version, in compilation order.

    Parameters
    ----------
    fmi_version : int
        2 or 3.

    Returns
    -------
    tuple of str
        The glue of that version, the shared sources and the generated ones (FMI 2.0:
        modelDescription.xml's SourceFiles; FMI 3.0: buildDescription.xml's).
    """
    return (_GLUE[check_fmi_version(fmi_version)], *_C_SHARED, *_GENERATED_C)


#: The C files of the FMI 2.0 FMU in compilation order (modelDescription.xml's SourceFiles).
FMU_C_SOURCES = fmu_c_sources(2)


def source_files(source_dir: Path | None = None, fmi_version: int = 2) -> dict[str, Path]:
    """The files that go under ``sources/`` in the archive: archive name -> path.

    Parameters
    ----------
    source_dir : Path, optional
        The ``fmu`` directory (default :data:`FMU_SOURCE_DIR`).
    fmi_version : int
        2 or 3: which glue.
    """
    source_dir = Path(source_dir or FMU_SOURCE_DIR)
    hand_written = fmu_c_sources(fmi_version)[: 1 + len(_C_SHARED)]
    files = {name: source_dir / name for name in hand_written + _HEADERS}
    files.update({name: source_dir / "generated" / name for name in _GENERATED_C + _GENERATED_H})
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise FMUError(f"FMU sources missing: {', '.join(missing)}")
    return files


def fmi_include_dir() -> Path:
    """Directory of the FMI 2.0 and 3.0 headers shipped with fmpy (``fmi2Functions.h``,
    ``fmi3Functions.h``)."""
    import fmpy

    include = Path(fmpy.__file__).resolve().parent / "c-code"
    for header in ("fmi2Functions.h", "fmi3Functions.h"):
        if not (include / header).is_file():
            raise FMUError(f"{header} not found in {include} (is fmpy installed fully?)")
    return include


def _binary_dir(fmi_version: int = 2) -> str:
    """Platform folder of this machine (binaries/<platform>) of an FMI version."""
    import fmpy

    # FMI 2.0: e.g. linux64; FMI 3.0: the platform tuple, e.g. x86_64-linux
    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


def _build_description(fmi_version: int) -> str:
    """FMI 3.0's sources/buildDescription.xml: the C files of the binary."""
    files = "\n".join(
        f'      <SourceFile name="{name}"/>' for name in fmu_c_sources(fmi_version)
    )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
        f'  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}">\n'
        '    <SourceFileSet language="C99">\n'
        f"{files}\n"
        "    </SourceFileSet>\n  </BuildConfiguration>\n</fmiBuildDescription>\n"
    )


def _shared_library_suffix() -> str:
    return {"darwin": ".dylib", "win32": ".dll"}.get(sys.platform, ".so")


def build_fmu(
    output_path: str | os.PathLike[str],
    compiler: str | None = None,
    extra_flags: Sequence[str] = (),
    fmi_version: int = 2,
) -> Path:
    """Compile the C sources and write the FMU archive.

    Parameters
    ----------
    output_path : path
        Where to write the ``.fmu`` (parent directories are created; an existing file is
        replaced atomically).
    compiler : str, optional
        C compiler command (default: ``$CC`` or ``gcc``).
    extra_flags : sequence of str, optional
        Compiler flags after :data:`COMPILE_FLAGS`, e.g. ``("-g", "-fsanitize=address")`` for
        an instrumented build (the fuzzing campaigns in ``fuzz/``); empty for the real FMU.
    fmi_version : int
        2 (FMI 2.0, the default) or 3 (FMI 3.0): the same model behind the glue of that
        version.

    Returns
    -------
    Path
        The written archive.

    Raises
    ------
    FMUError
        If the compiler is missing or fails (the message names the command).
    """
    output_path = Path(output_path).resolve()
    fmi_version = check_fmi_version(fmi_version)
    compiler = compiler or os.environ.get("CC", "gcc")
    if shutil.which(compiler) is None:
        raise FMUError(f"C compiler {compiler!r} not found on PATH (set CC or install gcc)")
    files = source_files(fmi_version=fmi_version)
    model_description = FMU_SOURCE_DIR / MODEL_DESCRIPTIONS[fmi_version]
    binary_name = MODEL_IDENTIFIER + _shared_library_suffix()
    output_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="brachiation-fmu-") as tmp:
        tmp_dir = Path(tmp)
        binary = tmp_dir / binary_name
        cmd = [
            compiler,
            *COMPILE_FLAGS,
            *extra_flags,
            f"-I{fmi_include_dir()}",
            f"-I{FMU_SOURCE_DIR}",
            f"-I{FMU_SOURCE_DIR / 'generated'}",
            *(str(files[name]) for name in fmu_c_sources(fmi_version)),
            "-o",
            str(binary),
            "-lm",
        ]
        try:
            result = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as exc:
            raise FMUError(f"could not run {compiler!r}: {exc}") from exc
        if result.returncode != 0:
            raise FMUError(
                f"compiling the FMU failed (exit {result.returncode}): {' '.join(cmd)}\n"
                f"{result.stderr.strip()}"
            )
        archive = tmp_dir / (MODEL_IDENTIFIER + ".fmu")
        with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.write(model_description, "modelDescription.xml")
            zf.write(binary, f"binaries/{_binary_dir(fmi_version)}/{binary_name}")
            for name, path in sorted(files.items()):
                zf.write(path, f"sources/{name}")
            if fmi_version == 3:  # FMI 3.0 lists the sources here, not in the description
                zf.writestr("sources/buildDescription.xml", _build_description(fmi_version))
            readme = FMU_SOURCE_DIR / "README.md"
            if readme.is_file():  # FMI 2.0 and 3.0: documentation/index.html is the entry
                zf.writestr("documentation/index.html", _documentation_html(readme))
        # write next to the target, then rename: readers never see a half-written archive
        fd, partial = tempfile.mkstemp(dir=output_path.parent, suffix=".fmu.partial")
        os.close(fd)
        shutil.copyfile(archive, partial)
        os.chmod(partial, 0o644)  # mkstemp makes it private; an FMU is meant to be shared
        os.replace(partial, output_path)
    return output_path


def _documentation_html(readme: Path) -> str:
    """fmu/README.md as a self-contained HTML page (the text, preformatted)."""
    import html

    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{MODEL_IDENTIFIER} FMU</title></head>\n<body><pre>\n"
        f"{html.escape(readme.read_text(encoding='utf-8'))}</pre></body></html>\n"
    )


def sources_hash(fmi_version: int = 2) -> str:
    """SHA-256 (hex, 16 digits) of everything the FMU is built from, and the build flags."""
    digest = hashlib.sha256()
    digest.update(" ".join(COMPILE_FLAGS).encode())
    files = dict(source_files(fmi_version=fmi_version))
    description = MODEL_DESCRIPTIONS[fmi_version]
    files[description] = FMU_SOURCE_DIR / description
    if (FMU_SOURCE_DIR / "README.md").is_file():  # the archive's documentation/index.html
        files["README.md"] = FMU_SOURCE_DIR / "README.md"
    for name in sorted(files):
        digest.update(name.encode())
        digest.update(files[name].read_bytes())
    return digest.hexdigest()[:16]


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "brachiation-cosim"


#: The environment variable naming a prebuilt FMU of each FMI version.
PREBUILT_VARIABLES = {2: "BRACHIATION_FMU", 3: "BRACHIATION_FMU3"}


def default_fmu_path(fmi_version: int = 2) -> Path:
    """The FMU other commands use: the prebuilt one if named, else a cached build.

    The prebuilt FMU is named by ``$BRACHIATION_FMU`` (FMI 2.0) or ``$BRACHIATION_FMU3``
    (FMI 3.0). The cache file is ``<cache>/BrachiationRobot-<hash>.fmu`` (FMI 3.0:
    ``BrachiationRobot-fmi3-<hash>.fmu``) with ``<cache>`` =
    ``$XDG_CACHE_HOME/brachiation-cosim`` (default ``~/.cache/brachiation-cosim``) and
    ``<hash>`` from :func:`sources_hash`, so any change of the sources triggers a rebuild.

    Parameters
    ----------
    fmi_version : int
        2 or 3.

    Raises
    ------
    FMUError
        If the variable names a missing file, or the build fails.
    """
    fmi_version = check_fmi_version(fmi_version)
    variable = PREBUILT_VARIABLES[fmi_version]
    prebuilt = os.environ.get(variable)
    if prebuilt:
        path = Path(prebuilt)
        if not path.is_file():
            raise FMUError(f"{variable}={prebuilt} does not name an existing file")
        return path
    tag = "" if fmi_version == 2 else "fmi3-"
    path = _cache_dir() / f"{MODEL_IDENTIFIER}-{tag}{sources_hash(fmi_version)}.fmu"
    if not path.is_file():
        build_fmu(path, fmi_version=fmi_version)
    return path


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``brachiation-cosim build-fmu``."""
    parser.add_argument(
        "-o",
        "--output",
        default=MODEL_IDENTIFIER + ".fmu",
        help="path of the FMU to write (default: %(default)s)",
    )
    parser.add_argument("--cc", default=None, help="C compiler (default: $CC or gcc)")
    parser.add_argument(
        "--fmi-version",
        type=int,
        choices=FMI_VERSIONS,
        default=2,
        help="FMI version of the FMU: 2 (FMI 2.0) or 3 (FMI 3.0) (default: %(default)s)",
    )


def command(args: argparse.Namespace) -> int:
    """Build the FMU and print where it went."""
    version = getattr(args, "fmi_version", 2)
    path = build_fmu(args.output, compiler=args.cc, fmi_version=version)
    print(
        f"wrote {path} ({path.stat().st_size} bytes, FMI {version}.0 ME+CS, sources included)"
    )
    return 0
