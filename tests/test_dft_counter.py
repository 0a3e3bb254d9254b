"""The counter-based noise of compiled DFT runs: Threefry-2x32-20 against its published
known-answer vectors, and the normal numbers made from it against the normal distribution."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from torchfield.dft import counter

# Random123's known-answer vectors for threefry2x32 with 20 rounds: (counter, key, output)
KNOWN = [
    ((0x00000000, 0x00000000), (0x00000000, 0x00000000), (0x6B200159, 0x99BA4EFE)),
    ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF), (0x1CB996FC, 0xBB002BE7)),
    ((0x243F6A88, 0x85A308D3), (0x13198A2E, 0x03707344), (0xC4923A9C, 0x483DF7A0)),
]


@pytest.mark.parametrize("ctr, key, out", KNOWN)
def test_threefry_gives_the_published_words(ctr, key, out):
    words = counter.threefry2x32(*(torch.tensor(v, dtype=torch.int64) for v in (*key, *ctr)))
    assert tuple(int(w) for w in words) == out


def test_threefry_agrees_with_a_uint32_numpy_implementation():
    """The int64-masked words against the same rounds in numpy's wrapping uint32 arithmetic."""
    rng = np.random.default_rng(0)
    k0, k1, c0, c1 = (rng.integers(0, 2 ** 32, 1000, dtype=np.uint64).astype(np.uint32) for _ in range(4))
    with np.errstate(over="ignore"):
        keys = (k0, k1, k0 ^ k1 ^ np.uint32(0x1BD11BDA))
        x0, x1 = c0 + k0, c1 + k1
        for i in range(20):
            r = np.uint32(counter.ROTATIONS[i % 8])
            x0 = x0 + x1
            x1 = ((x1 << r) | (x1 >> (np.uint32(32) - r))) ^ x0
            if i % 4 == 3:
                s = (i + 1) // 4
                x0 = x0 + keys[s % 3]
                x1 = x1 + keys[(s + 1) % 3] + np.uint32(s)
    ours = counter.threefry2x32(*(torch.from_numpy(v.astype(np.int64)) for v in (k0, k1, c0, c1)))
    np.testing.assert_array_equal(ours[0].numpy(), x0.astype(np.int64))
    np.testing.assert_array_equal(ours[1].numpy(), x1.astype(np.int64))


def test_the_normal_numbers_are_standard_normal_and_uncorrelated():
    keys = counter.row_keys(torch.tensor([7, 9]), torch.tensor([0, 5]), batch=3)  # 2 elements x 3 variants
    z = torch.stack([counter.normal(keys, t, (1, 4001), torch.float64) for t in range(1, 11)])  # (steps, rows, 1, n)
    assert z.shape == (10, 6, 1, 4001) and torch.isfinite(z).all()
    flat = z.flatten().numpy()
    assert abs(flat.mean()) < 4 / np.sqrt(flat.size) and abs(flat.var() - 1) < 0.01
    assert stats.kstest(flat, "norm").pvalue > 1e-3
    pairs = [(z[1:], z[:-1]), (z[:, 1:], z[:, :-1]), (z[..., 1:], z[..., :-1]), (z[..., 1::2], z[..., 0:-1:2])]
    for a, b in pairs:  # step to step, row to row, cell to cell, the two halves of a Box-Muller pair
        assert abs(np.corrcoef(a.flatten().numpy(), b.flatten().numpy())[0, 1]) < 0.01
    assert torch.equal(counter.normal(keys, 3, (1, 4001), torch.float64), z[2])  # a pure function of (key, step)


def test_row_keys_differ_by_element_and_variant_and_follow_the_run_key():
    keys = counter.row_keys(torch.tensor([1, 2]), torch.tensor([0, 1, 2]), batch=4)
    assert keys[0].shape == (12,) and len(set(zip(keys[0].tolist(), keys[1].tolist()))) == 12
    other = counter.row_keys(torch.tensor([1, 3]), torch.tensor([0, 1, 2]), batch=4)
    assert not torch.equal(other[0], keys[0])
    a = counter.run_key(torch.Generator().manual_seed(5))
    assert torch.equal(a, counter.run_key(torch.Generator().manual_seed(5))) and ((a >= 0) & (a < 2 ** 32)).all()


def test_a_runs_few_row_keys_as_python_integers_are_the_tensor_forms():
    """Up to 64 rows, the keys are folded with Python integers; they equal Threefry's tensor form."""
    key = torch.tensor([0xDEADBEEF, 12345], dtype=torch.int64)
    for elements, batch in ((torch.tensor([0, 3, 17]), 5), (torch.tensor([2**31 - 1]), 64), (torch.tensor([4, 9]), 40)):
        k0, k1 = counter.row_keys(key, elements, batch)
        e0, e1 = counter.threefry2x32(key[0], key[1], elements, torch.zeros_like(elements))
        variants = torch.arange(batch)
        r0, r1 = counter.threefry2x32(e0[:, None], e1[:, None], variants[None, :], torch.ones_like(variants)[None, :])
        assert torch.equal(k0, r0.reshape(-1)) and torch.equal(k1, r1.reshape(-1))
        assert k0.dtype == torch.int64 and bool((k0 >= 0).all() and (k0 < 2**32).all())
