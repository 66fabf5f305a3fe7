import json
import subprocess
import sys

import pytest

from actuators.sets import available_sets
from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.commands.simulate import main
from hyq_cosim.multibody.testrun import run
from output_checks import check_image, figure_pixels


def test_simulate_writes_summary_and_figures(tmp_path):
    """Catches a command whose summary.json differs from the library's run of the same gait (another
    config, a unit converted on the way), a standing robot that does not stand, and truncated, blank or
    wrongly sized figures."""
    rc = main(["--gait", "stand", "--duration", "1.5", "--out", str(tmp_path)])
    assert rc == 0
    written = json.loads((tmp_path / "summary.json").read_text())
    library, _ = run("stand", 1.5, ModelConfig())
    timing = ("wall_s", "realtime_factor", "wall_per_sim_s")
    assert {k: v for k, v in written.items() if k not in timing + ("config",)} == \
        {k: v for k, v in library.items() if k not in timing}
    assert written["config"]["step_size"] == ModelConfig().step_size
    assert written["duration_s"] == pytest.approx(1.5) and written["status"] == "ok" and not written["fell"]
    # statics: the feet carry the weight (84.8 kg, docs/robot.md), none pulls, the trunk does not walk off
    assert written["mass_kg"] == pytest.approx(84.756, abs=1e-9)
    assert written["mean_normal_force_over_weight"] == pytest.approx(1.0, abs=0.01)
    assert written["min_normal_force_N"] >= 0.0
    assert abs(written["distance_m"]) < 1e-3 and written["max_foot_creep_m"] < 1e-5
    for name, figsize in (("trunk_height.png", (7, 3.2)), ("normal_forces.png", (7, 6.5)),
                          ("joint_angles.png", (7, 6.5))):
        check_image(tmp_path / name, figure_pixels(figsize, 120))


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
