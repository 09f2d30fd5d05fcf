"""``torch_threads``: a run's thread count is its own and the caller's comes back."""

import pytest
import torch

from lightsout.threads import torch_threads


def test_the_count_is_set_inside_and_restored_after():
    before = torch.get_num_threads()
    other = 1 if before != 1 else 2
    with torch_threads(other):
        assert torch.get_num_threads() == other
    assert torch.get_num_threads() == before


def test_restored_when_the_block_raises():
    before = torch.get_num_threads()
    other = 1 if before != 1 else 2
    with pytest.raises(RuntimeError, match="boom"), torch_threads(other):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("n", [0, None])
def test_zero_or_none_leaves_the_count_alone(n):
    before = torch.get_num_threads()
    with torch_threads(n):
        assert torch.get_num_threads() == before
    assert torch.get_num_threads() == before


def test_a_negative_count_is_refused():
    with pytest.raises(ValueError, match="-1"), torch_threads(-1):
        pass
