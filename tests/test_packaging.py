"""One installed namespace: the wheel holds one top-level name, and a PyPI distribution called
``train``, ``baselines`` or ``bench`` beside it cannot shadow the project's layers."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # builds a wheel / starts Pythons


def test_the_wheel_has_one_top_level_name_and_carries_the_package_data(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(ROOT)], check=True, capture_output=True, text=True)
    (wheel,) = tmp_path.glob("quad_gym-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"quad_gym"}, top
    for must in ("quad_gym/baselines/agdi.py", "quad_gym/train/inference/policy.py", "quad_gym/bench/cli.py",
                 "quad_gym/baselines/tuned/agdi.json", "quad_gym/train/recipes/ppo_residual_agdi.toml",
                 "quad_gym/train/policies/ppo_residual_agdi/set.json", "quad_gym/train/export/c/common.c"):
        assert must in names, must


def test_stub_distributions_named_like_the_layers_do_not_shadow_them(tmp_path):
    for name in ("train", "baselines", "bench"):  # what `pip install train` etc. would put in site-packages
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("raise ImportError('the PyPI stub, not quad_gym')\n")
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}
    for command in (["train", "--help"], ["bench", "--help"], ["demo", "--help"]):
        p = subprocess.run([sys.executable, "-m", "quad_gym.cli", *command], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, (command, p.stderr[-500:])
        assert "usage: quad-gym" in p.stdout
