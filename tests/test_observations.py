"""The 196-number observation layout."""

import jax.numpy as jp
import numpy as np
import pytest

from quadteam import observations as obs


def test_four_agents_give_196():
    assert obs.AGENT_SIZE == 46 and obs.PAYLOAD_SIZE == 12
    assert obs.observation_size(4) == 196


def _fields(num_agents):
    # Every number tells where it came from: agent * 100 + field index in the block.
    out = {}
    for name, n in obs.AGENT_LAYOUT:
        start = obs.AGENT_SLICES[name].start
        vals = [[a * 100 + start + k for k in range(n)] for a in range(num_agents)]
        out[name] = jp.asarray(vals, jp.float32) if n > 1 else jp.asarray(vals, jp.float32)[:, 0]
    return out


def test_rows_are_ego_first_then_cyclic_then_payload():
    blocks = obs.agent_block(**_fields(4))
    assert blocks.shape == (4, 46)
    payload = obs.payload_block(
        p=jp.array([1.0, 2, 3]), theta=jp.zeros(3), v=jp.zeros(3), omega=jp.array([0, 0, 9.0])
    )
    full = obs.assemble(blocks, payload)
    assert full.shape == (4, 196)
    # Row 2 starts with agent 2's block, then agents 3, 0, 1.
    np.testing.assert_array_equal(full[2, :46], blocks[2])
    np.testing.assert_array_equal(full[2, 46:92], blocks[3])
    np.testing.assert_array_equal(full[2, 92:138], blocks[0])
    # Row 0 is the canonical team order.
    np.testing.assert_array_equal(full[0, :184], blocks.reshape(-1))
    # agent_index finds a field wherever it sits.
    s = obs.agent_index(4, row=2, agent=0, name="contact")
    np.testing.assert_array_equal(full[2, s], [34, 35, 36, 37])
    np.testing.assert_array_equal(full[:, obs.payload_index(4, "omega")][:, 2], 9.0)


def test_a_field_of_the_wrong_width_is_refused():
    fields = _fields(4)
    fields["p_R"] = jp.zeros((4, 3))
    with pytest.raises(ValueError, match="p_R"):
        obs.agent_block(**fields)
