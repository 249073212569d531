"""sea_agent.ppo.buffer: step storage -> TensorDict, done flags, what counts as an override."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_agent.ppo import buffer as limits
from sea_agent.ppo.buffer import BufferError, EpisodeBuffer, concat_episodes, is_overridden, learn_mask
from sea_agent.ppo.policy import PolicyOutput
from sea_msgs.msg import CurrentCommand


def out(action: float = 0.1, version: int = 3) -> PolicyOutput:
    current = max(-0.75, min(0.75, action * 0.75))
    return PolicyOutput(current, action, -0.9, 0.05, 1.1, version, False)


def test_limit_codes_mirror_sea_msgs():
    for name in ("NONE", "SATURATION", "BOUNDARY", "ESTOP", "SHUTOFF", "STALE", "INVALID", "CLAMP", "DISARMED"):
        assert getattr(limits, f"LIMIT_{name}") == getattr(CurrentCommand, f"LIMIT_{name}"), name


@pytest.mark.parametrize("limit, requested, applied, expected", [
    (limits.LIMIT_NONE, 0.3, 0.3, False),
    (limits.LIMIT_NONE, 0.3, None, False),
    (limits.LIMIT_SATURATION, 0.75, 0.75, False),  # the policy's own clip to the bounds
    (limits.LIMIT_BOUNDARY, 0.3, -0.2, True),
    (limits.LIMIT_BOUNDARY, -0.2, -0.2, True),  # replaced, even if by chance by the same value
    (limits.LIMIT_STALE, 0.3, 0.0, True),
    (limits.LIMIT_CLAMP, 0.3, 0.3, True),
    (limits.LIMIT_ESTOP, 0.1, 0.0, True),
    (limits.LIMIT_SHUTOFF, 0.1, 0.0, True),
    (limits.LIMIT_DISARMED, 0.1, 0.0, True),
    (limits.LIMIT_NONE, 0.3, 0.1, True),  # applied differs without a limit code: still not the policy's
])
def test_is_overridden(limit, requested, applied, expected):
    assert is_overridden(limit, requested, applied) is expected


def fill(buf: EpisodeBuffer, n: int, overridden_at=()) -> list[np.ndarray]:
    obs = [np.array([0.01 * i, 0.1, -1.0, 2.0 * i, 3.0 * i]) for i in range(n + 1)]
    for i in range(n):
        limit = limits.LIMIT_BOUNDARY if i in overridden_at else limits.LIMIT_NONE
        applied = -0.2 if i in overridden_at else None
        buf.add(obs[i], out(0.1 * i, version=3), -0.001 * i, obs[i + 1], applied, limit)
    return obs


def test_tensordict_assembly():
    buf = EpisodeBuffer(4)
    obs = fill(buf, 5, overridden_at={2})  # grows past its capacity
    buf.finish(terminated=False, truncated=True)
    td = buf.to_tensordict()
    assert td.batch_size == (5,)
    np.testing.assert_allclose(td["observation"].numpy(), np.stack(obs[:5]), rtol=1e-6)
    np.testing.assert_allclose(td["next", "observation"].numpy(), np.stack(obs[1:]), rtol=1e-6)
    torch.testing.assert_close(td["action"][:, 0], torch.tensor([0.0, 0.1, 0.2, 0.3, 0.4]))
    assert td["action"].shape == (5, 1) and td["sample_log_prob"].shape == (5,)
    assert td["next", "reward"].shape == (5, 1)
    torch.testing.assert_close(td["next", "reward"][:, 0], torch.tensor([0.0, -0.001, -0.002, -0.003, -0.004]))
    assert td["overridden"].tolist() == [False, False, True, False, False]
    assert td["limit"].tolist() == [0, 0, 2, 0, 0]
    torch.testing.assert_close(td["applied_current_a"][2], torch.tensor(-0.2))
    torch.testing.assert_close(td["applied_current_a"][3], td["requested_current_a"][3])
    assert (td["policy_version"] == 3).all()
    assert td["next", "done"][:, 0].tolist() == [False] * 4 + [True]
    assert td["next", "truncated"][:, 0].tolist() == [False] * 4 + [True]
    assert not td["next", "terminated"].any()
    assert buf.overridden_steps == 1


def test_terminated_episode_and_reuse():
    buf = EpisodeBuffer(10)
    fill(buf, 3)
    buf.finish(terminated=True, truncated=False)
    td = buf.to_tensordict()
    assert td["next", "terminated"][-1].item() and not td["next", "truncated"].any()
    buf.clear()
    fill(buf, 2)
    buf.finish(terminated=False, truncated=True)
    td2 = buf.to_tensordict()
    assert td2.batch_size == (2,) and not td2["next", "terminated"].any()
    assert td["next", "terminated"][-1].item(), "to_tensordict returns copies"


def test_learn_mask_choices():
    buf = EpisodeBuffer(10)
    fill(buf, 4, overridden_at={0, 3})
    buf.finish(terminated=False, truncated=True)
    td = buf.to_tensordict()
    assert learn_mask(td, "mask").tolist() == [False, True, True, False]
    assert learn_mask(td, "keep").tolist() == [True] * 4
    with pytest.raises(ValueError):
        learn_mask(td, "terminate")


def test_bad_steps_and_episodes():
    buf = EpisodeBuffer(10)
    with pytest.raises(BufferError, match="empty"):
        buf.finish(terminated=False, truncated=True)
    with pytest.raises(BufferError, match="reward"):
        buf.add([0.0] * 5, out(), float("nan"), [0.0] * 5)
    with pytest.raises(BufferError, match="observation"):
        buf.add([0.0, 0.0, float("inf"), 0.0, 0.0], out(), 0.0, [0.0] * 5)
    assert len(buf) == 0, "a refused step is not stored"
    fill(buf, 2)
    with pytest.raises(BufferError, match="first"):
        buf.to_tensordict()
    with pytest.raises(BufferError, match="either"):
        buf.finish(terminated=True, truncated=True)
    buf.finish(terminated=False, truncated=True)
    with pytest.raises(BufferError, match="already finished"):
        buf.add([0.0] * 5, out(), 0.0, [0.0] * 5)


def test_concat_episodes():
    eps = []
    for n in (3, 4):
        buf = EpisodeBuffer(10)
        fill(buf, n)
        buf.finish(terminated=False, truncated=True)
        eps.append(buf.to_tensordict())
    batch = concat_episodes(eps)
    assert batch.batch_size == (7,) and batch["next", "done"][:, 0].tolist() == [0, 0, 1, 0, 0, 0, 1]
    with pytest.raises(BufferError):
        concat_episodes([eps[0][:2]])


@settings(max_examples=200, deadline=None)
@given(limit=st.integers(0, 8), requested=st.floats(-0.75, 0.75),
       applied=st.one_of(st.none(), st.floats(-1.5, 1.5)))
def test_override_classification_property(limit, requested, applied):
    """Overridden exactly when a safety mechanism acted or the applied current is not the request."""
    expected = limit in limits.OVERRIDE_LIMITS or (applied is not None and abs(applied - requested) > 1e-6)
    assert is_overridden(limit, requested, applied) is expected
    assert limit not in (limits.LIMIT_NONE, limits.LIMIT_SATURATION) or is_overridden(limit, requested, requested) \
        is False


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 8), st.floats(-1.5, 1.5)), min_size=2, max_size=40))
def test_mask_never_lets_an_overridden_step_into_the_policy_loss(steps):
    buf = EpisodeBuffer(8)
    for i, (limit, applied) in enumerate(steps):
        buf.add([0.0, 0.0, 0.0, float(i), 0.0], out(0.2), -0.001, [0.0, 0.0, 0.0, float(i + 1), 0.0], applied, limit)
    buf.finish(terminated=False, truncated=True)
    td = buf.to_tensordict()
    mask = learn_mask(td, "mask")
    for i, (limit, applied) in enumerate(steps):
        assert bool(mask[i]) is not is_overridden(limit, 0.15, applied)
