"""`transfer`: the stand trial, tiny (2 s episodes), from the command line to curves.csv and summary.md."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from sea_lab import transfer

STAND = Path(__file__).resolve().parents[3] / "config" / "stands" / "heavy-sticky.yaml"
FIELDS = ["method", "seed", "stand_episode", "mae_train_n", "max_overshoot_pct", "estops", "boundary_hits",
          "mae_chirp_n", "mae_sine_0p1hz_n"]


def tiny(out: Path, *extra: str) -> list[str]:
    return ["--stand", str(STAND), "--stand-episodes", "3", "--seeds", "2", "--episode-seconds", "2",
            "--eval-seconds", "2", "--out", str(out), *extra]


def rows_of(out: Path) -> list[dict[str, str]]:
    with open(out / "curves.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_tiny_stand_trial_writes_a_row_per_stand_episode_and_a_summary(tmp_path, capsys):
    out = tmp_path / "trial"
    assert transfer.main(tiny(out, "--workers", "2")) == 0
    rows = rows_of(out)
    assert set(FIELDS) <= set(rows[0])
    methods = ("base", "tuned-pid", "scratch", "residual")
    for m in methods:
        for seed in (1, 2):
            mine = [r for r in rows if r["method"] == m and r["seed"] == str(seed)]
            assert [int(r["stand_episode"]) for r in mine] == [1, 2, 3], (m, seed)
            assert all(float(r["mae_chirp_n"]) > 0 and float(r["mae_sine_0p1hz_n"]) > 0 for r in mine)
    # The base never changes: one evaluation for all its rows; the tuned PID's rows name gains.
    base = [r for r in rows if r["method"] == "base"]
    assert len({r["mae_chirp_n"] for r in base}) == 1
    assert all("kp_a_per_n=" in r["gains"] for r in rows if r["method"] == "tuned-pid")
    # Seeds differ: the learners' own episodes are not copies of each other.
    scratch = [r["mae_train_n"] for r in rows if r["method"] == "scratch"]
    assert len(set(scratch)) == len(scratch)
    assert (out / "curves.png").stat().st_size > 10_000
    text = (out / "summary.md").read_text()
    assert "Written by `ros2 run sea_lab transfer" in text and "| residual | 2 |" in text
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("transfer: ") and " beats " in ln]
    assert [ln.split()[1] for ln in lines] == ["base", "scratch", "residual"]
    assert all(ln.endswith("/2 seeds)") and "beats tuned-pid after" in ln for ln in lines)


def test_a_rerun_keeps_finished_jobs_and_reruns_the_rest(tmp_path, capsys):
    out = tmp_path / "trial"
    args = tiny(out, "--methods", "base,residual", "--seeds", "1")
    assert transfer.main(args) == 0
    first = rows_of(out)
    kept = [r for r in first if r["method"] == "base"]
    with open(out / "curves.csv", "w", newline="") as fh:  # a run killed before residual's job ended
        w = csv.DictWriter(fh, fieldnames=list(first[0]))
        w.writeheader()
        w.writerows(kept + [r for r in first if r["method"] == "residual"][:1])
    capsys.readouterr()
    assert transfer.main(args) == 0
    assert "1 jobs (1 method-seeds already in" in capsys.readouterr().out
    again = rows_of(out)
    assert [r for r in again if r["method"] == "base"] == kept
    # A later command with another method keeps the rows of these.
    assert transfer.main(tiny(out, "--methods", "scratch", "--seeds", "1")) == 0
    assert {r["method"] for r in rows_of(out)} == {"base", "residual", "scratch"}
    res = [(r["stand_episode"], r["mae_train_n"], r["mae_chirp_n"]) for r in again if r["method"] == "residual"]
    assert res == [(r["stand_episode"], r["mae_train_n"], r["mae_chirp_n"]) for r in first
                   if r["method"] == "residual"]  # the same seed gives the same episodes


def test_the_residual_starts_at_the_base(tmp_path):
    """Stand episode 1: the residual's deterministic controller is the base's within a few percent."""
    out = tmp_path / "trial"
    reference = STAND.parents[1] / "pid_tuned.yaml"  # the base's own gains as the "reference": equal MAE
    assert transfer.main(tiny(out, "--methods", "base,residual", "--seeds", "1", "--stand-episodes", "1",
                              "--reference-pid", str(reference))) == 0
    by = {r["method"]: r for r in rows_of(out)}
    for key in ("mae_chirp_n", "mae_sine_0p1hz_n"):
        assert float(by["residual"][key]) == pytest.approx(float(by["base"][key]), rel=0.1)
    text = (out / "summary.md").read_text()
    assert f"chirp {float(by['base']['mae_chirp_n']):.2f} N" in text and "- base: +0 %" in text


@pytest.mark.parametrize(("args", "message"), [
    (["--methods", "scratch,nope"], "--methods: unknown nope"),
    (["--methods", "base,base"], "named twice"),
    (["--seeds", "0"], "must be >= 1"),
    (["--episode-seconds", "nan"], "--episode-seconds"),
    (["--reference-pid", "/nonexistent/pid.yaml"], "--reference-pid: "),
])
def test_bad_options_are_named(tmp_path, capsys, args, message):
    assert transfer.main([*tiny(tmp_path / "x"), *args]) == 2
    assert message in capsys.readouterr().err


def test_a_bad_stand_file_is_named(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    assert transfer.main(["--stand", str(missing), "--out", str(tmp_path / "x")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("sea_sim:\n  ros__parameters:\n    plant:\n      pendulum_mass_kg: -3.0\n")
    assert transfer.main(["--stand", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "pendulum_mass_kg" in capsys.readouterr().err


def test_pretrained_methods_fine_tune_their_pretraining_run_of_the_same_seed(tmp_path, capsys):
    import yaml

    from sea_lab.experiment import main as experiment

    spec = tmp_path / "pretrain.yaml"
    spec.write_text(yaml.safe_dump({
        "study": "tiny-pretrain", "seeds": 1, "episodes": 1, "episode_seconds": 2.0, "checkpoint_every": 1,
        "env": {"randomise": "stand"}, "base": {"ppo.hidden_units": 32, "ppo.train_batch_size": 150},
        "variants": {"scratch": {}, "residual": {"formulation.residual_base": "tuned-pid",
                                                  "ppo.init_log_std": -1.6}}}))
    assert experiment([str(spec), "--out", str(tmp_path / "pre")]) == 0
    out = tmp_path / "trial"
    args = tiny(out, "--methods", "base,pretrained,pretrained-residual", "--seeds", "1",
                "--pretrained", str(tmp_path / "pre"), "--critic-warmup", "0")
    assert transfer.main(args) == 0
    rows = rows_of(out)
    assert {r["method"] for r in rows} == {"base", "pretrained", "pretrained-residual"}
    assert len(rows) == 9
    capsys.readouterr()
    # A seed the pretraining does not have is named before anything runs.
    assert transfer.main([*args[:-4], "--seeds", "2", "--pretrained", str(tmp_path / "pre")]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint in" in err and "scratch-s2" in err and "residual-s2" in err
    assert transfer.main(tiny(out, "--methods", "pretrained")) == 2
    assert "needs --pretrained" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["scratch", "residual"])
def test_the_stacked_evaluation_is_run_policys_on_the_stand(method):
    """Every stacked element scores as ``run_policy`` does alone (plant seed EVAL_SEED, stream 0)."""
    from sea_agent.config import load_agent_config
    from sea_agent.ppo.policy import FastPolicy
    from sea_agent.sim.scenarios import run_policy
    from sea_agent.sim.stacked import StackedPolicy
    from sea_sim.plant import load_plant_params
    from sea_task.trajectory import SineTrajectory, chirp_for

    cfgs = [transfer.method_config(method, load_agent_config(), s) for s in (1, 2)]
    trial = transfer.Trial(load_plant_params(STAND), cfgs[0], 1, 2.0, 3.0)
    stacked = StackedPolicy(cfgs)
    chirp, sine = transfer.evaluate_stack(stacked, cfgs[0], trial)
    for k, c in enumerate(cfgs):
        alone = FastPolicy(c)
        want = [run_policy(c, alone, traj, transfer.EVAL_SEED, 3.0, plant=trial.stand).mae_n
                for traj in (chirp_for(c.formulation, 3.0), SineTrajectory(0.1, c.formulation.force_amplitude_n))]
        assert [chirp[k], sine[k]] == pytest.approx(want, rel=1e-4), k  # float32 products: bmm vs addmm
    assert chirp[0] != chirp[1]  # two seeds' networks, not one


def test_a_resume_with_other_options_is_refused(tmp_path, capsys):
    out = tmp_path / "trial"
    assert transfer.main(tiny(out, "--methods", "base", "--seeds", "1", "--stand-episodes", "1")) == 0
    capsys.readouterr()
    assert transfer.main(tiny(out, "--methods", "base", "--seeds", "1", "--stand-episodes", "1",
                              "--eval-seconds", "3")) == 2
    err = capsys.readouterr().err
    assert "eval_seconds 2.0" in err and "3.0" in err and "another --out" in err


def test_a_failing_job_is_named_and_the_others_are_kept(tmp_path, capsys):
    """A broken pretrained run fails its own job; base's rows are written and the exit status says so."""
    pre = tmp_path / "pre"
    (pre / "scratch-s1" / "checkpoints").mkdir(parents=True)
    (pre / "scratch-s1" / "checkpoints" / "state.pt").write_bytes(b"not a checkpoint")
    (pre / "scratch-s1" / "config.yaml").write_text("agent: {}\n")
    (pre / "study.yaml").write_text("format: x\n")
    out = tmp_path / "trial"
    code = transfer.main(tiny(out, "--methods", "base,pretrained", "--seeds", "1", "--stand-episodes", "1",
                              "--pretrained", str(pre)))
    assert code == 1
    assert "transfer: error: pretrained seeds 1" in capsys.readouterr().err
    assert {r["method"] for r in rows_of(out)} == {"base"}


def test_the_summary_weighs_each_learner_against_the_best_pid_of_its_seed():
    def row(method, seed, chirp):
        return {"method": method, "seed": seed, "stand_episode": 1, "mae_chirp_n": chirp, "mae_sine_0p1hz_n": 1.0,
                "max_overshoot_pct": 10.0, "estops": 0}

    rows = [row("base", 1, 10.0), row("base", 2, 10.0), row("tuned-pid", 1, 30.0), row("tuned-pid", 2, 8.0),
            row("residual", 1, 6.0), row("residual", 2, 6.0)]
    text, _ = transfer.summarise(rows, ["base", "tuned-pid", "residual"], [1, 2], ("pid_stand.yaml", 12.0, 9.0))
    # Seed 1: the tuning came out worse than the base (30 N): the base (10 N) is the best PID. Seed 2: 8 N.
    assert "lowest of base, tuned-pid, the reference: 10.00 N, 8.00 N" in text
    assert "- residual: -40 %, -25 % (1/2 seeds 30 % or more below)" in text
