"""Build ``BrachiationRobot.fmu`` (FMI 2.0, Model Exchange and Co-Simulation) from ``fmu/``.

The FMU is hand-written C99 (``fmu/*.c``) on top of the generated equations
(``fmu/generated/robot_equations.c``), compiled with gcc (warnings are errors) against the FMI
2.0 headers that fmpy ships. The archive carries its sources (flat, under ``sources/``) so that
another tool can rebuild the binary, e.g. with ``fmpy.build.build_platform_binary``.

Sub-command ``brachiation-cosim build-fmu -o PATH``. Other commands call
:func:`default_fmu_path`, which builds on first use into a cache keyed by a hash of the
sources (or uses the prebuilt FMU named by the environment variable ``BRACHIATION_FMU``).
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
    "FMU_C_SOURCES",
    "source_files",
    "fmi_include_dir",
    "build_fmu",
    "default_fmu_path",
    "recording_callbacks",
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
#: exports only the fmi2 functions (``-fvisibility=hidden``; fmi2Functions.h marks those
#: visible), so the FMU's internal functions can neither clash with nor be interposed by
#: another library's symbols of the same name in the importing process.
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

#: Hand-written sources (in fmu/) and generated ones (in fmu/generated/).
_C_SOURCES = ("fmi2_glue.c", "model.c", "integrator.c")
_HEADERS = ("config.h", "model.h", "integrator.h")
_GENERATED_C = ("robot_equations.c", "model_variables.c")
_GENERATED_H = ("robot_equations.h", "model_variables.h")

#: The C files of the FMU in compilation order (modelDescription.xml's SourceFiles).
FMU_C_SOURCES = _C_SOURCES + _GENERATED_C


def source_files(source_dir: Path | None = None) -> dict[str, Path]:
    """The files that go under ``sources/`` in the archive: archive name -> path.

    Parameters
    ----------
    source_dir : Path, optional
        The ``fmu`` directory (default :data:`FMU_SOURCE_DIR`).
    """
    source_dir = Path(source_dir or FMU_SOURCE_DIR)
    files = {name: source_dir / name for name in _C_SOURCES + _HEADERS}
    files.update({name: source_dir / "generated" / name for name in _GENERATED_C + _GENERATED_H})
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise FMUError(f"FMU sources missing: {', '.join(missing)}")
    return files


def fmi_include_dir() -> Path:
    """Directory of the FMI 2.0 headers shipped with fmpy (``fmi2Functions.h``)."""
    import fmpy

    include = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (include / "fmi2Functions.h").is_file():
        raise FMUError(f"fmi2Functions.h not found in {include} (is fmpy installed fully?)")
    return include


def _binary_dir() -> str:
    """FMI 2.0 platform folder of this machine (binaries/<platform>)."""
    import fmpy

    return fmpy.platform  # e.g. linux64


def _shared_library_suffix() -> str:
    return {"darwin": ".dylib", "win32": ".dll"}.get(sys.platform, ".so")


def build_fmu(
    output_path: str | os.PathLike[str],
    compiler: str | None = None,
    extra_flags: Sequence[str] = (),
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
    compiler = compiler or os.environ.get("CC", "gcc")
    if shutil.which(compiler) is None:
        raise FMUError(f"C compiler {compiler!r} not found on PATH (set CC or install gcc)")
    files = source_files()
    model_description = FMU_SOURCE_DIR / "modelDescription.xml"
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
            *(str(files[name]) for name in FMU_C_SOURCES),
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
            zf.write(binary, f"binaries/{_binary_dir()}/{binary_name}")
            for name, path in sorted(files.items()):
                zf.write(path, f"sources/{name}")
            readme = FMU_SOURCE_DIR / "README.md"
            if readme.is_file():  # FMI 2.0: documentation/index.html is the entry point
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


def sources_hash() -> str:
    """SHA-256 (hex, 16 digits) of everything the FMU is built from, and the build flags."""
    digest = hashlib.sha256()
    digest.update(" ".join(COMPILE_FLAGS).encode())
    files = dict(source_files())
    files["modelDescription.xml"] = FMU_SOURCE_DIR / "modelDescription.xml"
    if (FMU_SOURCE_DIR / "README.md").is_file():  # the archive's documentation/index.html
        files["README.md"] = FMU_SOURCE_DIR / "README.md"
    for name in sorted(files):
        digest.update(name.encode())
        digest.update(files[name].read_bytes())
    return digest.hexdigest()[:16]


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "brachiation-cosim"


def default_fmu_path() -> Path:
    """The FMU other commands use: ``$BRACHIATION_FMU`` if set, else a cached build.

    The cache file is ``<cache>/BrachiationRobot-<hash>.fmu`` with ``<cache>`` =
    ``$XDG_CACHE_HOME/brachiation-cosim`` (default ``~/.cache/brachiation-cosim``) and
    ``<hash>`` from :func:`sources_hash`, so any change of the sources triggers a rebuild.

    Raises
    ------
    FMUError
        If ``BRACHIATION_FMU`` names a missing file, or the build fails.
    """
    prebuilt = os.environ.get("BRACHIATION_FMU")
    if prebuilt:
        path = Path(prebuilt)
        if not path.is_file():
            raise FMUError(f"BRACHIATION_FMU={prebuilt} does not name an existing file")
        return path
    path = _cache_dir() / f"{MODEL_IDENTIFIER}-{sources_hash()}.fmu"
    if not path.is_file():
        build_fmu(path)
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


def command(args: argparse.Namespace) -> int:
    """Build the FMU and print where it went."""
    path = build_fmu(args.output, compiler=args.cc)
    print(f"wrote {path} ({path.stat().st_size} bytes, FMI 2.0 ME+CS, sources included)")
    return 0
