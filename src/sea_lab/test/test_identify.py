"""identify: a known ARX transfer function recovered from a synthetic bag written with the project's bag writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from sea_data.bags import EpisodeBagWriter, default_typestore
from sea_lab import identify

A, B = (-1.5, 0.6), (20.0, 10.0)  # the "plant": F[k] = 1.5 F[k-1] - 0.6 F[k-2] + 20 u[k-1] + 10 u[k-2]


def write_bag(path: Path, ticks: int = 3000, noise_n: float = 0.02, topics=("/sea/force", "/current_cmd")) -> None:
    rng = np.random.default_rng(5)
    u = np.repeat(rng.choice([-0.1, 0.1], ticks // 5 + 1), 5)[:ticks]  # PRBS held 5 ticks
    f = np.zeros(ticks)
    for k in range(2, ticks):
        f[k] = -A[0] * f[k - 1] - A[1] * f[k - 2] + B[0] * u[k - 1] + B[1] * u[k - 2]
    measured = f + rng.normal(0.0, noise_n, ticks)
    types = default_typestore().types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Force, Cmd = types["sea_msgs/msg/ForceStamped"], types["sea_msgs/msg/CurrentCommand"]
    with EpisodeBagWriter(path) as bag:
        for k in range(ticks):
            ns, seq = 10**12 + k * 10_000_000, 400 + 4 * k
            header = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="sea")
            if "/sea/force" in topics:
                bag.write("/sea/force", ns, Force(header=header, llc_seq=seq, force_n=float(measured[k])))
            if "/current_cmd" in topics:
                bag.write("/current_cmd", ns, Cmd(header=header, llc_seq=seq, source=2, current_a=float(u[k]),
                                                  requested_a=float(u[k]), limit=0, motor_enable=True,
                                                  llc_rearm=False, policy_version=0))


def test_identify_recovers_a_known_transfer_function(tmp_path: Path) -> None:
    bag = tmp_path / "bags" / "excitation_000"
    write_bag(bag)
    out = tmp_path / "model.yaml"
    assert identify.main([str(tmp_path / "bags"), "--out", str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    assert (doc["fit"]["na"], doc["fit"]["nb"]) == (2, 2), "the lowest order that fits is the true one"
    np.testing.assert_allclose(doc["model"]["a"], A, rtol=0.02)
    np.testing.assert_allclose(doc["model"]["b"], B, rtol=0.02)
    assert doc["fit"]["validation_fit_pct"] > 95.0
    assert doc["fit"]["validation_sim_rmse_n"] < 0.5
    # (Least squares on an equation error is biased by output noise: this is why the noise is small.)


def test_a_bag_without_the_command_topic_is_refused_in_one_line(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "forces_only"
    write_bag(bag, ticks=200, topics=("/sea/force",))
    assert identify.main([str(bag), "--out", str(tmp_path / "m.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "/current_cmd" in err and "forces_only" in err
    assert not (tmp_path / "m.yaml").exists()


def test_not_a_bag_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert identify.main([str(tmp_path / "missing"), "--out", str(tmp_path / "m.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err
