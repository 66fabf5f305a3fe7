"""The figures of a learning run (issue 21 item 14): the learning curve shows the CoT of the policy
evaluations (what the user is after, beside the cost), and a learning that does not learn an impedance
profile writes no (flat) impedance figure."""
import numpy as np
import pytest

from controllers.rcf import default_params, group_slice
from hyq_cosim.figures import learning as figures


def history(updates: int, learn_impedance: bool, rng) -> list[dict]:
    """A learning's history: the gait (and the swing impedance if learned) moving, CoT falling."""
    mean = default_params()
    out = []
    for k in range(updates + 1):
        out.append({"update": k, "policy_cost": 20.0 - k, "mean": mean.tolist(), "best_cost": 20.0 - k,
                    "exploration_time_s": 15.0 * (k + 1), "cot_mech": 0.30 - 0.01 * k + 0.001 * rng.random(),
                    "rollouts": 1 + 3 * k})
        mean = mean.copy()
        mean[group_slice("gait")] *= 1 + 0.01 * rng.standard_normal(4)
        if learn_impedance:
            mean[group_slice("impedance")] += 50 * rng.standard_normal(10)
    return out


@pytest.fixture
def saved(monkeypatch):
    """The figures as they are saved (path name -> Figure)."""
    figs = {}
    real = figures.save_figure

    def keep(fig, path, *a, **k):
        figs[path.name] = fig
        return real(fig, path, *a, **k)
    monkeypatch.setattr(figures, "save_figure", keep)
    return figs


def test_the_learning_curve_shows_the_cot_of_every_policy_evaluation(tmp_path, saved):
    """A curve of the cost alone (or of anything but the recorded CoT) fails here."""
    h = history(6, True, np.random.default_rng(1))
    figures.learning_figures(h, default_params(), "flat-0.5", tmp_path)
    fig = saved["learning_curve.png"]
    cot = [e["cot_mech"] for e in h]
    shown = [(ax, line) for ax in fig.axes for line in ax.get_lines()
             if np.array_equal(np.asarray(line.get_ydata(), float), cot)]
    assert shown, "no line of the learning curve is the policy evaluations' CoT"
    ax, line = shown[0]
    assert list(line.get_xdata()) == [e["update"] for e in h]
    assert "CoT" in ax.get_ylabel()


def test_a_gait_only_learning_writes_no_impedance_figure(tmp_path):
    """The swing weights never move when the impedance group is not learned: a flat, meaningless figure."""
    paths = figures.learning_figures(history(6, False, np.random.default_rng(2)), default_params(), "flat-0.5", tmp_path)
    assert not (tmp_path / "impedance_profile.png").exists()
    assert [p.name for p in paths] == ["learning_curve.png", "gait_parameters.png"]


def test_a_learning_of_the_impedance_writes_its_figure(tmp_path):
    paths = figures.learning_figures(history(6, True, np.random.default_rng(3)), default_params(), "flat-0.5", tmp_path)
    assert (tmp_path / "impedance_profile.png").exists()
    assert [p.name for p in paths] == ["learning_curve.png", "impedance_profile.png", "gait_parameters.png"]
