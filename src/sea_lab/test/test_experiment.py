"""`ros2 run sea_lab experiment`: the smoke study end to end as an installed executable, resume, bad input."""

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from sea_lab.experiment import main
from sea_lab.study import StudyError, find_study, load_study

ROOT = Path(__file__).resolve().parents[3]


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_smoke_study_runs_as_the_installed_executable(tmp_path):
    out = tmp_path / "smoke"
    proc = subprocess.run(["ros2", "run", "sea_lab", "experiment", "smoke", "--workers", "2", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "ETA" in proc.stdout
    summary = rows(out / "summary.csv")
    assert [(r["variant"], r["seed"], r["episodes"]) for r in summary] == [("paper", "1", "3"), ("paper", "2", "3")]
    for r in summary:
        assert float(r["final_reward"]) < 0 and float(r["mae_sine_0p1hz_n"]) > 0 and float(r["mae_chirp_n"]) > 0
    assert summary[0]["final_reward"] != summary[1]["final_reward"]  # two seeds, two runs
    for run in ("paper-s1", "paper-s2"):
        episodes = rows(out / run / "episodes.csv")
        updates = rows(out / run / "updates.csv")
        assert [int(r["episode"]) for r in episodes] == [0, 1, 2]
        assert [int(r["policy_version"]) for r in episodes] == [0, 1, 2]
        assert [int(r["episode"]) for r in updates] == [0, 1, 2] and all(int(r["grad_steps"]) == 240 for r in updates)
        cfg = yaml.safe_load((out / run / "config.yaml").read_text())
        assert cfg["agent"]["trainer"]["ros__parameters"]["formulation.episode_seconds"] == 10.0
        state = torch.load(out / run / "checkpoints" / "state.pt", weights_only=False)
        assert state["episodes_done"] == 3 and state["run"]["learner"]["version"] == 3
    for metric in ("episode_reward", "kl", "entropy"):
        assert (out / "plots" / f"smoke_{metric}.png").stat().st_size > 1000
    # compare takes a study variant as one controller with a training seed per run
    from sea_lab import compare

    cmp_out = tmp_path / "cmp"
    assert compare.main(["--policies", f"smoke={out}:paper", "--baselines", "paper-pid", "--seeds", "1",
                         "--episode-seconds", "1.5", "--trajectories", "sine 0.1", "--out", str(cmp_out)]) == 0
    table = [r for r in rows(cmp_out / "table.csv") if r["condition"] == "sine 0.1"]
    by_name = {r["controller"]: r for r in table}
    assert set(by_name) == {"smoke", "paper-pid"}
    assert int(by_name["smoke"]["training_seeds"]) == 2 and int(by_name["paper-pid"]["training_seeds"]) == 1
    assert by_name["smoke"]["mae_n"] != by_name["paper-pid"]["mae_n"]
    assert compare.main(["--policies", f"{out}:lr_gamma", "--baselines", "", "--out", str(tmp_path / "x")]) == 2


def study_file(tmp_path: Path, **changes) -> Path:
    doc = yaml.safe_load((ROOT / "config" / "experiments" / "smoke.yaml").read_text())
    doc.update(changes)
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_runs_identical_over_the_study_are_trained_once_and_part_when_resumed_longer(tmp_path, capsys):
    """paper-lr's constant and lr_beta agree until lr_beta's decay starts: one is trained and copied; a
    resume past that point trains the copy on from where it was."""
    small = {"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.train_batch_size": 150}
    spec = study_file(tmp_path, seeds=1, episodes=2, episode_seconds=2.0, checkpoint_every=1, base=small,
                      variants={"constant": {"ppo.lr_mid": 5e-5, "ppo.lr_end": 5e-5},
                                "held": {"ppo.lr_decay_start_episode": 3}})
    out = tmp_path / "s"
    assert main([str(spec), "--out", str(out)]) == 0
    assert "held-s1 = constant-s1" in capsys.readouterr().out
    const, held = out / "constant-s1", out / "held-s1"
    assert rows(held / "episodes.csv") == rows(const / "episodes.csv") and len(rows(const / "episodes.csv")) == 2
    assert yaml.safe_load((held / "config.yaml").read_text())["trained_as"] == "constant-s1"
    summary = {r["variant"]: r for r in rows(out / "summary.csv")}
    assert summary["held"]["final_reward"] == summary["constant"]["final_reward"]
    # The update after episode 4 is the first where held's rate is below the constant 5e-5.
    assert main(["--resume", str(out), "--episodes", "6"]) == 0
    a, b = rows(const / "episodes.csv"), rows(held / "episodes.csv")
    assert [r["episode"] for r in b] == ["0", "1", "2", "3", "4", "5"]
    assert [r["episode_reward"] for r in a[:5]] == [r["episode_reward"] for r in b[:5]]
    assert a[5]["episode_reward"] != b[5]["episode_reward"]
    record = yaml.safe_load((held / "config.yaml").read_text())
    assert "trained_as" not in record and record["copied_from"] == "constant-s1"


def test_reuse_copies_the_runs_of_another_study_that_train_alike_and_trains_the_rest(tmp_path, capsys):
    small = {"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.train_batch_size": 150}
    first = study_file(tmp_path, seeds=1, episodes=2, episode_seconds=2.0, checkpoint_every=1, base=small,
                       variants={"filtered": {"ppo.obs_norm": "running"}})
    a = tmp_path / "a"
    assert main([str(first), "--out", str(a)]) == 0
    second = tmp_path / "second.yaml"
    doc = yaml.safe_load(first.read_text())
    doc.update(study="second", episodes=3, variants={"plain": {"ppo.obs_norm": "none"}, "alpha": {}})
    second.write_text(yaml.safe_dump(doc))
    b = tmp_path / "b"
    with pytest.raises(SystemExit) as exit_info:
        main([str(second), "--out", str(b), "--reuse", str(tmp_path / "nope")])
    assert exit_info.value.code == 2 and "--reuse" in capsys.readouterr().err and not b.exists()
    assert main([str(second), "--out", str(b), "--reuse", str(a)]) == 0
    out = capsys.readouterr().out
    assert f"reused alpha-s1 <- {a / 'filtered-s1'} (2 episodes)" in out and "plain-s1 <-" not in out
    copied, source = rows(b / "alpha-s1" / "episodes.csv"), rows(a / "filtered-s1" / "episodes.csv")
    assert [r["episode_reward"] for r in copied[:2]] == [r["episode_reward"] for r in source]
    assert len(copied) == 3 and len(rows(b / "plain-s1" / "episodes.csv")) == 3  # trained on / trained here
    assert yaml.safe_load((b / "alpha-s1" / "config.yaml").read_text())["copied_from"].startswith(str(a))


def test_resume_continues_exactly(tmp_path):
    """2 episodes, stop, resume to 3 == 3 episodes straight (rewards and final weights)."""
    spec = study_file(tmp_path, seeds=1, episodes=2, episode_seconds=2.0, checkpoint_every=1,
                      base={"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.train_batch_size": 150})
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([str(spec), "--out", str(a)]) == 0
    assert main(["--resume", str(a), "--episodes", "3"]) == 0
    assert main([str(spec), "--episodes", "3", "--out", str(b)]) == 0
    ra, rb = rows(a / "paper-s1" / "episodes.csv"), rows(b / "paper-s1" / "episodes.csv")
    assert [r["episode"] for r in ra] == ["0", "1", "2"]
    assert [r["episode_reward"] for r in ra] == [r["episode_reward"] for r in rb]
    sa = torch.load(a / "paper-s1" / "checkpoints" / "state.pt", weights_only=False)["run"]["learner"]
    sb = torch.load(b / "paper-s1" / "checkpoints" / "state.pt", weights_only=False)["run"]["learner"]
    for key in sa["policy"]:
        assert torch.equal(sa["policy"][key], sb["policy"][key]), key
    # --report (what an interrupted study is summarised with) evaluates from the checkpoint.
    (a / "summary.csv").unlink()
    (a / "paper-s1" / "eval.json").unlink()
    assert main(["--report", str(a)]) == 0
    (row,) = rows(a / "summary.csv")
    assert row["episodes"] == "3" and row["mae_chirp_n"] == rows(b / "summary.csv")[0]["mae_chirp_n"]


def test_a_randomised_study_resumes_exactly_and_is_not_the_nominal_one(tmp_path, capsys):
    """env: randomise: each run's stands are drawn from its own seed's stream, checkpointed with it."""
    small = {"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.train_batch_size": 150}
    spec = study_file(tmp_path, seeds=1, episodes=2, episode_seconds=2.0, checkpoint_every=1, base=small,
                      env={"randomise": "stand"})
    (tmp_path / "n").mkdir()
    nominal = study_file(tmp_path / "n", seeds=1, episodes=3, episode_seconds=2.0, checkpoint_every=1, base=small)
    a, b, n = tmp_path / "a", tmp_path / "b", tmp_path / "nominal"
    assert main([str(spec), "--out", str(a)]) == 0
    assert yaml.safe_load((a / "study.yaml").read_text())["env"]["randomise"]["lever_arm_m"] == [0.16, 0.2]
    assert main(["--resume", str(a), "--episodes", "3"]) == 0
    assert main([str(spec), "--episodes", "3", "--out", str(b)]) == 0
    ra, rb = rows(a / "paper-s1" / "episodes.csv"), rows(b / "paper-s1" / "episodes.csv")
    assert [r["episode_reward"] for r in ra] == [r["episode_reward"] for r in rb]
    assert main([str(nominal), "--out", str(n)]) == 0
    rn = rows(n / "paper-s1" / "episodes.csv")
    assert [r["episode_reward"] for r in rn] != [r["episode_reward"] for r in rb]
    capsys.readouterr()
    c = tmp_path / "c"  # a randomised study may not take a nominal run as its own
    assert main([str(spec), "--episodes", "3", "--out", str(c), "--reuse", str(n)]) == 0
    assert "copied" not in capsys.readouterr().out
    assert [r["episode_reward"] for r in rows(c / "paper-s1" / "episodes.csv")] == [r["episode_reward"] for r in rb]


@pytest.mark.parametrize(("args", "message"), [
    (["no-such-study"], "unknown study 'no-such-study'"),
    (["smoke", "--workers", "3"], "--workers 3: between 1 and the study's 2 runs to train"),
    (["smoke", "--seeds", "0"], "'seeds' = 0 is outside [1, 64]"),
    (["smoke", "--episodes", "x"], "invalid int value"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main([*args, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()


@pytest.mark.parametrize(("changes", "message"), [
    ({"variants": {"x": {"ppo.clip_epsilon": -1.0}}}, "variant 'x'"),
    ({"variants": {"x": {"ppo.no_such_key": 1}}}, "no_such_key"),
    ({"variants": {}}, "'variants' must be a non-empty mapping"),
    ({"episode_seconds": 0.01}, "'episode_seconds' must be a number in [1, 3600]"),
    ({"colour": "blue"}, "unknown key(s) colour"),
    ({"env": {"noise": 1}}, "'env' must be a mapping with the one key 'randomise'"),
    ({"env": {"randomise": "somewhere"}}, "'env.randomise' must be 'stand' or a mapping"),
    ({"env": {"randomise": {"pendulum_mass_kg": [30.0, 20.0]}}}, "'env.randomise': "),
])
def test_malformed_or_out_of_range_study_files_are_refused(tmp_path, changes, message):
    with pytest.raises(StudyError, match=None) as exc:
        load_study(study_file(tmp_path, **changes))
    assert message in str(exc.value)


def test_resume_of_a_folder_that_is_not_a_study(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    with pytest.raises(SystemExit) as exc:
        main(["--resume", str(tmp_path / "run")])
    assert exc.value.code == 2
    assert "is not a study folder" in capsys.readouterr().err


def test_shipped_studies_parse():
    for name in ("smoke", "paper-lr", "obs-filter", "rllib-semantics", "pretrain-stand"):
        study = load_study(find_study(name))
        assert study.runs() and len({r.name for r in study.runs()}) == len(study.runs())
    lr = {r.variant: r.cfg.ppo for r in load_study(find_study("paper-lr")).runs()}
    from sea_agent.ppo.schedule import LrSchedule

    assert LrSchedule.from_config(lr["constant"])(2000) == 5e-5
    assert LrSchedule.from_config(lr["lr_alpha"])(1280) == pytest.approx(5e-6)
    assert LrSchedule.from_config(lr["lr_beta"])(500) == 5e-5
    assert LrSchedule.from_config(lr["lr_beta"])(1780) == pytest.approx(5e-6)


def test_ctrl_c_checkpoints_every_run_and_resume_finishes(tmp_path):
    import signal

    spec = study_file(tmp_path, seeds=2, episodes=6, episode_seconds=2.0, checkpoint_every=1000, progress_every=1,
                      base={"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.train_batch_size": 150})
    out = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, "-m", "sea_lab.experiment", str(spec), "--workers", "2", "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:  # the first progress line: the workers are in their rounds
            lines.append(line)
            if "ETA" in line:
                break
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 130, "".join(lines) + rest
    assert "every run checkpointed" in rest
    for run in ("paper-s1", "paper-s2"):
        state = torch.load(out / run / "checkpoints" / "state.pt", weights_only=False)
        assert 0 <= state["episodes_done"] < 6  # the stop's own checkpoint (the periodic one is every 1000)
        # A run whose worker had not finished a round yet has no episodes.csv: no rows.
        csv_file = out / run / "episodes.csv"
        assert (len(rows(csv_file)) if csv_file.exists() else 0) == state["episodes_done"]
    done = [torch.load(out / r / "checkpoints" / "state.pt", weights_only=False)["episodes_done"]
            for r in ("paper-s1", "paper-s2")]
    assert max(done) >= 1  # the progress line came after a finished round
    # One worker now: runs that stopped at different episodes are stacked apart and each finishes.
    assert main(["--resume", str(out)]) == 0
    for run in ("paper-s1", "paper-s2"):
        assert [int(r["episode"]) for r in rows(out / run / "episodes.csv")] == list(range(6))


def test_a_residual_study_keeps_the_base_gains_it_was_made_with(tmp_path):
    from sea_agent.control.baselines import GAIN_KEYS, load_tuned_gains
    from sea_lab.study import parse_study, run_key, study_record

    spec = study_file(tmp_path, variants={"plain": {}, "res": {"formulation.residual_base": "tuned-pid"}})
    study = load_study(spec)
    now = load_tuned_gains()
    assert study.residual_base_gains == {k: getattr(now, k) for k in GAIN_KEYS}
    assert study.env_config().base_gains == now
    record = study_record(study)
    record["residual_base_gains"] = {**record["residual_base_gains"], "kp_a_per_n": 0.005}  # another tuning
    again = parse_study(record, "study.yaml")
    assert again.env_config().base_gains.kp_a_per_n == 0.005  # the recorded gains, not the file's
    keys = {r.name: run_key(r, 3) for r in study.runs()}
    keys_again = {r.name: run_key(r, 3) for r in again.runs()}
    assert keys["plain-s1"] == keys_again["plain-s1"] and keys["res-s1"] != keys_again["res-s1"]


def test_a_dob_residual_study_keeps_the_dob_it_was_made_with(tmp_path):
    from sea_agent.control.baselines import load_dob
    from sea_lab.study import parse_study, run_key, study_record

    spec = study_file(tmp_path, variants={"pid": {"formulation.residual_base": "tuned-pid"},
                                          "dob": {"formulation.residual_base": "dob"}})
    study = load_study(spec)
    gains, dob = load_dob()
    env = study.env_config("dob")
    assert env.base_gains == gains and env.base_dob == dob
    assert study.env_config("tuned-pid").base_dob is None  # each base with its own recorded settings
    record = study_record(study)
    record["residual_base_dob"] = {**record["residual_base_dob"], "q_cutoff_hz": 4.0}
    again = parse_study(record, "study.yaml")
    assert again.env_config("dob").base_dob.q_cutoff_hz == 4.0
    keys = {r.name: run_key(r, 3) for r in study.runs()}
    keys_again = {r.name: run_key(r, 3) for r in again.runs()}
    assert keys["pid-s1"] == keys_again["pid-s1"] and keys["dob-s1"] != keys_again["dob-s1"]
    record["residual_base_dob"] = {**record["residual_base_dob"], "model_b": [1e-12]}
    with pytest.raises(StudyError, match="residual_base_dob"):
        parse_study(record, "study.yaml")
