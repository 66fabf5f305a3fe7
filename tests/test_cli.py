import json
import subprocess
import sys

import pytest

from actuators.sets import available_sets
from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.commands.simulate import main


def test_simulate_writes_summary_and_figures(tmp_path):
    rc = main(["--gait", "stand", "--duration", "1.5", "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("mass_kg", "duration_s", "wall_s", "realtime_factor", "mean_trunk_height_m", "distance_m",
                "fell", "min_normal_force_N", "max_foot_creep_m"):
        assert key in summary
    assert summary["duration_s"] == pytest.approx(1.5)
    for name in ("trunk_height.png", "normal_forces.png", "joint_angles.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["--gait", "gallop"], "stand, sine-trot"),
    (["--gait", "stand", "--terrain", "ice"], "flat, cobblestones"),
    (["--gait", "stand", "--duration", "-1"], "--duration"),
    (["--duration", "-1"], "--duration"),
    (["--gait", "stand", "--step-size", "-0.001"], "--step-size"),
    (["--terrain", "flat"], "apply to the --gait test gaits"),
    (["--scenario", "mars-0.5"], "shipped: cobblestones-0.3"),
    (["--actuators", "pneumatic"], ", ".join(available_sets())),      # every shipped set named
])
def test_bad_arguments_are_clear_errors(args, message, capsys):
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_config_errors_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="model.step_size"):
        ModelConfig(step_size=-1)
    with pytest.raises(ValueError, match="contact.stiffness"):
        ModelConfig.from_dict({"contact": {"stiffness": 0}})
    with pytest.raises(ValueError, match="unknown key"):
        ModelConfig.from_dict({"stepsize": 0.001})
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[model]\nintegrator = 'Leapfrog'\n")
    assert main(["--gait", "stand", "--config", str(cfg)]) == 2


def test_module_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "hyq_cosim.simulate", "--gait", "unknown"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "unknown" in out.stderr
