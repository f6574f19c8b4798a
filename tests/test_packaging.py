"""Packaging: pepc_warp.kernels / pepc_warp.terrains are mapped from kernels/ and terrains/; benchmarks/ and
scripts/ stay out of the wheel."""

import subprocess
import sys
import zipfile
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_package_list_covers_every_package_folder():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        "pepc_warp." + p.parent.relative_to(ROOT / "pepc_warp").as_posix().replace("/", ".")
        for p in (ROOT / "pepc_warp").glob("**/__init__.py")
        if p.parent != ROOT / "pepc_warp"
    }
    found |= {"pepc_warp", "pepc_warp.kernels", "pepc_warp.terrains"}
    assert listed == found


def test_mapped_packages_import_from_the_project():
    import pepc_warp.kernels
    import pepc_warp.terrains

    assert Path(pepc_warp.kernels.__file__).parent == ROOT / "kernels"
    assert Path(pepc_warp.terrains.__file__).parent == ROOT / "terrains"


def test_wheel_contains_mapped_packages(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
    )
    wheel = next(tmp_path.glob("pepc_warp-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "pepc_warp/kernels/__init__.py" in names
    assert "pepc_warp/terrains/__init__.py" in names
    assert "pepc_warp/assets/go1.xml" in names
    leaked = [n for n in names if n.startswith(("kernels/", "terrains/", "benchmarks/", "scripts/"))]
    assert not leaked, "top-level folders leaked"
