"""The parts of the build pyproject.toml cannot declare: the C extensions, the packaged DBC and its map."""

import hashlib
import shutil
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_py import build_py


def _source_hash(source: str) -> list[tuple[str, str]]:
    """The SHA-256 of a C source, compiled into its module (canhil.compiled compares it with the source an
    editable checkout has now)."""
    digest = hashlib.sha256((Path(__file__).parent / source).read_bytes()).hexdigest()
    return [("SOURCE_SHA256", f'"{digest}"')]


CORE = Extension(
    "canhil._core",
    sources=["src/canhil/_core.c"],
    define_macros=_source_hash("src/canhil/_core.c"),
    # No fused multiply-adds: the compiled arithmetic must give the same bits as the Python it replaced.
    extra_compile_args=["-O2", "-ffp-contract=off"],
)

TRACECORE = Extension(
    "canhil._tracecore",
    sources=["src/canhil/_tracecore.c"],
    define_macros=_source_hash("src/canhil/_tracecore.c"),
    extra_compile_args=["-O2", "-ffp-contract=off"],  # raw * scale + offset rounded twice, as Python does
)


class BuildPy(build_py):
    """Also put the network definition and its map into the wheel as canhil/data/canhil.dbc and canhil.toml (an
    editable install reads dbc/ of the checkout instead)."""

    def run(self) -> None:
        super().run()
        if not self.editable_mode:
            target = Path(self.build_lib) / "canhil" / "data"
            target.mkdir(parents=True, exist_ok=True)
            for name in ("canhil.dbc", "canhil.toml"):
                shutil.copyfile(Path(__file__).parent / "dbc" / name, target / name)


setup(ext_modules=[CORE, TRACECORE], cmdclass={"build_py": BuildPy})
