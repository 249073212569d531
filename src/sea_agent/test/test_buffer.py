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


def test_overridden_mask_is_is_overridden_element_by_element():
    rng = np.random.default_rng(0)
    limit = np.repeat(np.arange(9, dtype=np.uint8), 50)
    requested = rng.uniform(-0.75, 0.75, limit.size)
    applied = np.where(rng.random(limit.size) < 0.5, requested, requested + rng.choice([1e-7, 1e-5, -0.2], limit.size))
    got = limits.overridden_mask(limit, requested, applied)
    assert got.tolist() == [is_overridden(int(c), float(r), float(a))
                            for c, r, a in zip(limit, requested, applied, strict=True)]


@pytest.mark.parametrize("lengths", [(7, 7, 7), (3, 9, 1, 9), (12,)])
def test_batch_buffer_gives_the_tensordicts_of_episode_buffers(lengths):
    """B episodes written a step of all at a time give, element by element, the EpisodeBuffer's TensorDict."""
    rng = np.random.default_rng(len(lengths))
    b = len(lengths)
    batch = limits.BatchEpisodeBuffer(b, capacity_steps=4)  # grows past its capacity
    alone = [EpisodeBuffer(4) for _ in range(b)]
    obs = rng.normal(size=(b, 5))
    for t in range(max(lengths)):
        action, log_prob, loc, scale = (rng.normal(size=b) for _ in range(4))
        requested = np.clip(action, -1.0, 1.0) * 0.75
        applied = np.where(rng.random(b) < 0.7, requested, -0.2)
        limit = np.where(applied == requested, limits.LIMIT_NONE, limits.LIMIT_BOUNDARY).astype(np.uint8)
        reward, next_obs, version = -rng.random(b), rng.normal(size=(b, 5)), np.full(b, 3 + t, np.int64)
        batch.add(obs, action, log_prob, loc, scale, version, reward, next_obs, requested, applied, limit,
                  limits.overridden_mask(limit, requested, applied))
        for k, buf in enumerate(alone):
            if t < lengths[k]:
                buf.add(obs[k], PolicyOutput(float(requested[k]), float(action[k]), float(log_prob[k]),
                                             float(loc[k]), float(scale[k]), int(version[k]), False),
                        float(reward[k]), next_obs[k], float(applied[k]), int(limit[k]))
            if t == lengths[k] - 1:
                ended_early = lengths[k] < max(lengths)
                buf.finish(terminated=ended_early, truncated=not ended_early)
                batch.finish(k, terminated=ended_early, truncated=not ended_early)
        obs = next_obs
    for k, buf in enumerate(alone):
        want, got = buf.to_tensordict(), batch.to_tensordict(k)
        assert list(got.keys(True, True)) == list(want.keys(True, True)) and got.batch_size == want.batch_size
        for key in want.keys(True, True):
            assert got[key].dtype == want[key].dtype and torch.equal(got[key], want[key]), (k, key)
        assert batch.overridden_steps(k) == buf.overridden_steps


def test_batch_buffer_refuses_non_finite_data_and_double_ends():
    batch = limits.BatchEpisodeBuffer(2, 8)
    zeros, obs = np.zeros(2), np.zeros((2, 5))
    bad = obs.copy()
    bad[1, 3] = np.nan
    for next_obs in (obs, bad):
        batch.add(obs, zeros, zeros, zeros, np.ones(2), np.zeros(2, np.int64), zeros, next_obs, zeros, zeros,
                  np.zeros(2, np.uint8), np.zeros(2, bool))
    batch.finish(0, terminated=False, truncated=True)
    with pytest.raises(BufferError, match="already finished"):
        batch.finish(0, terminated=False, truncated=True)
    with pytest.raises(BufferError, match="non-finite data at step 1 of element 1"):
        batch.finish(1, terminated=False, truncated=True)
    with pytest.raises(BufferError, match="finish"):
        batch.to_tensordict(1)
