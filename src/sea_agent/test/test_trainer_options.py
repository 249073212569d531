"""The trainer's command line: what it passes on, and bad values named before a node starts."""

from __future__ import annotations

import pytest

from sea_agent.nodes.trainer_node import parse_options, residual_overrides


def test_seed_checkpoint_every_and_residual_bases_parse() -> None:
    opts = parse_options(["--seed", "7", "--checkpoint-every", "1", "--residual", "dob"])
    assert (opts.seed, opts.checkpoint_every, opts.residual) == (7, 1, "dob")
    assert residual_overrides(opts.residual)["formulation.residual_base"] == "dob"
    assert parse_options([]).seed is None and parse_options([]).checkpoint_every is None


@pytest.mark.parametrize(("argv", "message"), [
    (["--seed", "-1"], "--seed must be"),
    (["--seed", str(2**31)], "--seed must be"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be"),
    (["--residual", "lqr"], "invalid choice: 'lqr'"),
])
def test_bad_values_are_named(capsys, argv, message) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_options(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
