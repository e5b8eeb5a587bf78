"""Entry points: controllers and commands by name, ``quad_gym`` naming nothing above it,
and a third-party distribution adding a controller and a command."""

import ast
import re
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from quad_gym import cli, plugins

ROOT = Path(__file__).resolve().parent.parent
UPPER = ("baselines", "train", "bench", "benchmarks", "scripts", "torch", "stable_baselines3")


@pytest.mark.slow
def test_quad_gym_imports_and_names_no_upper_package():
    """No import of an upper layer, and no ``"module:attr"`` string naming one (the form
    importlib loads), anywhere in quad_gym/."""
    load_string = re.compile(r"\b(%s)(\.\w+)*:\w+" % "|".join(UPPER))
    for path in sorted((ROOT / "quad_gym").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""] if node.level == 0 else []
            else:
                mods = []
            for m in mods:
                assert m.split(".")[0] not in UPPER, f"{path.relative_to(ROOT)} imports {m}"
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert not load_string.search(node.value), f"{path.relative_to(ROOT)} names {node.value!r}"


def test_registered_controllers_carry_name_detail_and_feedback_gains():
    from dataclasses import fields

    names = plugins.controller_names()
    assert names[:4] == ("agdi", "gdi", "pid", "se3")
    for name in names:
        cls = plugins.controller_class(name)
        assert cls.name == name
        assert cls.detail and isinstance(cls.detail, str)
        gains = {f.name for f in fields(cls.Gains)}
        assert cls.feedback_gains and set(cls.feedback_gains) <= gains, name
    with pytest.raises(ValueError, match="unknown controller 'nope'.*agdi"):
        plugins.controller_class("nope")


def test_a_checkout_without_installed_metadata_reads_its_pyproject(monkeypatch):
    """An uninstalled checkout (no metadata at all) still finds its controllers and commands."""
    import tomllib

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    monkeypatch.setattr(metadata, "entry_points", lambda **kw: [])
    plugins.clear_cache()
    try:
        for group in (plugins.CONTROLLERS, plugins.COMMANDS):
            eps = plugins.entry_points(group)
            assert {n: ep.value for n, ep in eps.items()} == declared[group]
        assert plugins.controller_class("agdi").name == "agdi"
    finally:
        plugins.clear_cache()


def test_the_residual_default_is_the_registered_name_agdi():
    from quad_gym.envs.batch import DEFAULT_REFERENCE_CONTROLLER

    assert DEFAULT_REFERENCE_CONTROLLER == "agdi"
    env = gym.make("QuadAGDI-v0", action_mode="residual", task="hover", wind="none", randomize="none")
    assert type(env.unwrapped.batch.controller).__name__ == "AGDI"
    # A saved config that spells the class out ("module:Class") still loads.
    env2 = gym.make("QuadAGDI-v0", action_mode="residual", reference_controller="quad_gym.baselines.pid:PID")
    assert type(env2.unwrapped.batch.controller).__name__ == "PID"
    with pytest.raises(ValueError, match="reference_controller 'nope'.*registered"):
        gym.make("QuadAGDI-v0", action_mode="residual", reference_controller="nope").reset(seed=0)


def _fake_distribution(root: Path) -> Path:
    """A minimal installed distribution: a module and a ``.dist-info`` with entry points."""
    pkg = root / "fake_quad_plugin.py"
    pkg.write_text(textwrap.dedent('''
        """A third-party package: one controller and one quad-gym command."""
        import numpy as np
        from quad_gym.baselines.base import Controller, Gains


        class HoverThrustGains(Gains):
            pass


        class HoverThrust(Controller):
            """Every rotor at the nominal hover speed, whatever the state."""
            name = "hover_thrust"
            detail = "open loop: hover speed on every rotor"
            feedback_gains = ()
            Gains = HoverThrustGains

            def reset(self, mask=None):
                pass

            def compute(self, measured, reference):
                self._check_inputs(measured, reference)
                self.omega[:] = self.vehicle.hover_omega
                return self.omega


        def main(argv):
            print("fake command got", list(argv))
            return 7
    '''))
    info = root / "fake_quad_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-quad-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[quad_gym.controllers]\nhover_thrust = fake_quad_plugin:HoverThrust\n\n"
        "[quad_gym.commands]\nfake-cmd = fake_quad_plugin:main\n")
    return root


@pytest.fixture
def fake_plugin(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(_fake_distribution(tmp_path)))
    yield
    sys.modules.pop("fake_quad_plugin", None)


@pytest.mark.slow  # near the fast tier's 2 CPU-s guard on a fresh machine
def test_a_third_party_distribution_adds_a_controller_and_a_command(fake_plugin, capsys):
    from quad_gym.baselines.rollout import controller_names, rollout

    assert "hover_thrust" in controller_names()
    assert plugins.controller_names()[:4] == ("agdi", "gdi", "pid", "se3")  # this project's come first
    r = rollout("hover_thrust", num_envs=2, seed=0, task="hover", wind="none", randomize="none",
                episode_length=0.5)
    hover = plugins.controller_class("hover_thrust")(num_envs=1).vehicle.hover_omega
    np.testing.assert_allclose(r.omega_cmd[:-1], hover)
    env = gym.make("QuadAGDI-v0", action_mode="residual", reference_controller="hover_thrust", task="hover")
    env.reset(seed=0)
    assert type(env.unwrapped.batch.controller).__name__ == "HoverThrust"
    assert cli.main(["fake-cmd", "a", "b"]) == 7
    assert "fake command got ['a', 'b']" in capsys.readouterr().out
    cli.main([])
    assert "fake-cmd" in capsys.readouterr().out


@pytest.mark.slow  # installs a fake distribution and rescans the metadata
def test_cli_lists_the_commands_and_explains_a_missing_dependency(tmp_path, monkeypatch, capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    for name in ("bench", "demo", "reproduce", "train"):
        assert name in out
    (tmp_path / "needs_mpl.py").write_text("import matplotlib_not_installed_here\n\ndef main(argv):\n    return 0\n")
    info = tmp_path / "needs_mpl-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: needs-mpl\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[quad_gym.commands]\nneeds-mpl = needs_mpl:main\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert cli.main(["needs-mpl"]) == 2
    assert "a dependency is missing" in capsys.readouterr().err
    assert plugins.extras_providing("matplotlib")[0] == "plot"
    assert plugins.extras_providing("stable_baselines3") == ["rl"]
