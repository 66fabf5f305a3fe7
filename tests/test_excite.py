"""The excitation trial (issue 23, ``trial --excite``): a sweep the supervisor lets through by construction,
the trunk held on a stand in rehearsal, and a log from which the calibration identifies what a trot's
cannot (the HAA flow gain: a trot barely moves the HAA joints)."""
from __future__ import annotations

import numpy as np
import pytest

from hyq_cosim.trials.excite import Excitation


def _limits():
    from hyq_cosim.robot.description import load_hyq
    from hyq_cosim.trials.trial import hw_limits
    return hw_limits(load_hyq())


def test_the_default_sweep_stays_inside_every_supervisor_limit_and_starts_and_ends_at_rest():
    """Sampled at the 4 ms cycle from a pose at the middle of each joint's range: every q_d change per cycle
    below the slew limit, every desired velocity below the velocity limit, q_d inside the range less the
    soft margin, and q_d = q0 with zero velocity at the start and after the sweep (no jump on either side).
    Catches a chirp whose rate term (the sweep's f(t) grows) or ramp term is missing from the velocity."""
    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import load_hyq
    L = _limits()
    ex = Excitation()
    ex.check(L, 4e-3)
    kinds = [j.kind for j in joint_infos(load_hyq())]
    q0 = 0.5 * (L.lower + L.upper)
    a = ex.amplitudes(q0, kinds, L.lower, L.upper, L.soft_margin)
    t = np.arange(0, ex.duration + 0.5, 4e-3)
    ref = [ex.reference(tk, q0, a) for tk in t]
    q_d, qd_d = np.array([r[0] for r in ref]), np.array([r[1] for r in ref])
    assert np.abs(np.diff(q_d, axis=0)).max() < L.slew
    assert np.abs(qd_d).max() < L.velocity
    assert (q_d >= L.lower + L.soft_margin).all() and (q_d <= L.upper - L.soft_margin).all()
    assert np.allclose(q_d[0], q0) and np.allclose(qd_d[0], 0) and np.allclose(q_d[-1], q0) and np.allclose(qd_d[-1], 0)
    # the analytic velocity is the derivative of the position (central differences at 0.1 ms)
    h = 1e-4
    for tk in (1.3, 6.0, 11.5):
        fd = (ex.reference(tk + h, q0, a)[0] - ex.reference(tk - h, q0, a)[0]) / (2 * h)
        assert np.allclose(fd, ex.reference(tk, q0, a)[1], rtol=1e-5, atol=1e-6)


def test_a_sweep_the_supervisor_would_stop_is_refused_before_any_bus_opens(tmp_path):
    """Too fast (f_end 30 Hz at 0.15 rad: 0.11 rad of q_d per cycle), or gains beyond the supervisor's: a ValueError naming
    the limit, raised by rehearse before the boards or the simulated robot exist."""
    from hyq_cosim.trials import trial as T
    with pytest.raises(ValueError, match="slew limit"):
        Excitation(f_end=30.0).check(_limits(), 4e-3)
    with pytest.raises(ValueError, match="gains"):
        Excitation(kp={"haa": 5000.0, "hfe": 200.0, "kfe": 200.0}).check(_limits(), 4e-3)
    with pytest.raises(ValueError, match="slew limit"):
        T.rehearse("flat-0.5", out=tmp_path / "t", excite=Excitation(f_end=30.0))
    assert not (tmp_path / "t" / "frames.blf").exists()


def test_the_stand_holds_the_trunk_and_the_excitation_log_identifies_the_haa_flow_gain(tmp_path):
    """A short sweep (4 s) rehearsed on a plant whose HAA flow gain is 0.78: no supervisor fault, the trunk's
    attitude exactly constant (the stand), the feet never touch the ground, the joints swing by their
    amplitude, and the calibration of the HAA flow gain from the log is identifiable and within 5 % of the
    truth (or its interval holds it). A trot's log of the same plant leaves it unidentifiable (docs)."""
    import csv
    from hyq_cosim.calibration import calibrate
    from hyq_cosim.plants import load_plant
    from hyq_cosim.trials import trial as T
    truth = 0.78
    ex = Excitation(duration=4.0, ramp=0.5)
    r = T.rehearse("flat-0.5", out=tmp_path / "excite", plant=load_plant({"actuators.haa.flow_gain_scale": truth}),
                   excite=ex)
    assert r.status == "ok" and not r.summary["faults"], (r.status, r.summary["faults"])
    assert r.summary["mode"] == "excitation rehearsal" and r.summary["excitation"]["duration"] == 4.0
    with open(tmp_path / "excite" / "telemetry.csv") as fh:
        rows = list(csv.DictReader(fh))
    euler = np.array([[float(row[k]) for k in ("yaw", "pitch", "roll")] for row in rows])
    assert np.ptp(euler, axis=0).max() == 0.0                          # held on the stand
    q = np.array([[float(row[f"q{j}"]) for j in range(12)] for row in rows])
    swing = 0.5 * np.ptp(q, axis=0)
    assert (swing[0::3] > 0.5 * ex.amplitude["haa"]).all() and (swing[1::3] > 0.5 * ex.amplitude["hfe"]).all()
    cal = calibrate([tmp_path / "excite"], fit="actuators", out=tmp_path / "cal", parameters=["flow_gain_scale"],
                    kinds=("haa",))
    (p,) = cal.report["parameters"]
    assert p["identifiable"], p
    lo, hi = p["ci95"]
    assert abs(p["estimate"] - truth) <= 0.05 * truth or lo <= truth <= hi, p


def test_the_command_refuses_a_duration_with_excite(tmp_path, capsys):
    """Catches a --duration silently ignored: the sweep has its own length."""
    from hyq_cosim.commands.trial import main
    assert main(["--rehearse", "--excite", "--duration", "3", "--out", str(tmp_path / "t")]) == 2
    assert "--duration does not apply to --excite" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()
