"""The compiled ``default_rng`` streams against numpy's own generators, bit for bit."""

import os
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from merge_env.sim import draws, pcg64, seeding
from merge_env.sim.drivers import PRESETS
from merge_env.sim.pcg64 import NORMAL, UNIFORM, draw_rows, seed_states
from merge_env.sim.sampling import sample_scenarios

ROOT = Path(__file__).resolve().parents[3]
EDGE_SEEDS = [0, 1, 7, 2**31, 2**32 - 1, 2**32, 2**32 + 1, 12345678901234, 2**62 - 1, 2**63 - 1]


def _numpy_state(seed: int) -> list[int]:
    st = np.random.default_rng(seed).bit_generator.state["state"]
    return [st["state"] >> 64, st["state"] & (2**64 - 1), st["inc"] >> 64, st["inc"] & (2**64 - 1)]


def test_the_check_at_import_passed_here():
    """Without it the sampler would silently keep numpy's (slower) generators."""
    assert pcg64.NUMBA_STREAMS and pcg64.numba_streams_ok()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 2**63 - 1), min_size=1, max_size=8))
def test_seeding_is_numpys(seeds):
    """SeedSequence hashing and PCG64 seeding: the state and increment of ``default_rng(s)``."""
    got = seed_states(np.array(seeds, np.int64)).tolist()
    assert got == [_numpy_state(s) for s in seeds]


def test_seeding_at_the_word_boundaries():
    got = seed_states(np.array(EDGE_SEEDS, np.int64)).tolist()
    assert got == [_numpy_state(s) for s in EDGE_SEEDS]
    assert seeding.pcg64_states(np.array(EDGE_SEEDS))[3] == (
        (got[3][0] << 64) | got[3][1], (got[3][2] << 64) | got[3][3])


def test_draws_are_numpys_including_the_ziggurat_tails():
    """3,000 seeds x (uniforms, 300 normals, ...): every value equals numpy's calls on
    ``default_rng(seed)``. Normals beyond the ziggurat's base-layer edge ``r = 3.654`` come only
    from its tail loop (``idx == 0``), so those paths ran and agreed too."""
    seeds = np.concatenate([EDGE_SEEDS, np.random.default_rng(11).integers(0, 2**63 - 1, 2990)])
    kinds = np.array([UNIFORM, NORMAL, UNIFORM, NORMAL, NORMAL])
    counts = np.array([2, 150, 5, 150, 0])
    got = draw_rows(seeds.astype(np.int64), kinds, counts)
    assert got.shape == (3000, 307)
    for b, s in enumerate(seeds.tolist()):
        rng = np.random.default_rng(s)
        ref = np.concatenate([rng.random(2), rng.standard_normal(150), rng.random(5),
                              rng.standard_normal(150)])
        assert np.array_equal(got[b], ref), s
    z = np.concatenate([got[:, 2:152], got[:, 157:]])
    assert (np.abs(z) > pcg64._NOR_R).sum() > 20
    u = got[:, [0, 1, 152, 153, 154, 155, 156]]
    assert u.min() >= 0.0 and u.max() < 1.0


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_scenarios_equal_numpys_generators_for_every_preset(monkeypatch, preset):
    """500 scenarios (with 5 steps of innovations) drawn through the compiled streams equal
    those of numpy's ``default_rng`` per seed (no fast seeding either), field by field."""
    seeds = np.concatenate([EDGE_SEEDS, np.random.default_rng(3).integers(0, 2**63 - 1, 490)])
    fast = sample_scenarios(seeds, preset, n_steps=5)
    monkeypatch.setattr(draws, "NUMBA_STREAMS", False)
    monkeypatch.setattr(seeding, "FAST_SEEDING", False)
    ref = sample_scenarios(seeds, preset, n_steps=5)
    same = np.testing.assert_array_equal  # NaN equals NaN (unset driver-state fields)
    same(fast[2], ref[2])
    for part in ("scene", "drivers"):
        for f in fields(getattr(fast[0], part)):
            same(getattr(getattr(fast[0], part), f.name), getattr(getattr(ref[0], part), f.name),
                 err_msg=f"{part}.{f.name}")
    for f in fields(fast[1].drivers):
        same(getattr(fast[1].drivers, f.name), getattr(ref[1].drivers, f.name), err_msg=f.name)
    for name in ("vl_x0", "seeds", "home_center", "lane_idx", "leader0"):
        same(getattr(fast[1], name), getattr(ref[1], name), err_msg=name)
    assert not np.array_equal(fast[1].drivers.v0[:2], fast[1].drivers.v0[2:4])  # not one stream


def test_wrong_seed_count_is_a_clear_error():
    spec = (("a", draws.Sampled(draws.StandardNormal(), draws.Per.VEHICLE)),)
    with pytest.raises(ValueError, match=r"draw.gens: expected 2 seeds, got shape \(3,\)"):
        draws.draw(spec, None, draws.Dims(2, 3, 1), np.arange(3), draws.Layout.PER_SCENARIO)


def test_without_the_jit_numpys_generators_draw(tmp_path):
    """``NUMBA_DISABLE_JIT=1``: the streams would be interpreted loops, so the sampler keeps
    numpy's generators, and the same scenario comes out (no overflow warning on the way)."""
    code = ("import numpy as np\nfrom merge_env.sim import pcg64, seeding\n"
            "from merge_env.sim.sampling import sample_scenarios\n"
            "s = sample_scenarios([12345], 'i80_congested')[0].scene.x\n"
            "print(pcg64.NUMBA_STREAMS, seeding.FAST_SEEDING, s.tobytes().hex())\n")
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-c", code], env=env,
                         capture_output=True, text=True, check=True, cwd=tmp_path).stdout.split()
    assert out[:2] == ["False", "True"]
    assert out[2] == sample_scenarios([12345], "i80_congested")[0].scene.x.tobytes().hex()


@pytest.mark.parametrize("seed", [0, 2**63 - 1, 987654321])
def test_standard_normals_continue_a_generators_stream(seed):
    """``generator_words`` then ``standard_normals`` (the vector env's innovations) give what the
    generator itself would draw next, wherever it stands in its stream (here after a mixed
    prefix of draws; 30,000 normals pass the ziggurat's rejection and tail paths), and leave the
    generator where it was."""
    rng = np.random.default_rng(seed)
    rng.random(3)
    rng.standard_normal(11)
    words = pcg64.generator_words(rng)
    assert words is not None and words.dtype == np.uint64 and words.shape == (4,)
    before = rng.bit_generator.state
    got = np.empty(30_000)
    for lo in range(0, got.size, 1000):  # consecutive calls continue one stream
        pcg64.standard_normals(words, got[lo:lo + 1000])
    assert rng.bit_generator.state == before
    assert np.array_equal(got, rng.standard_normal(got.size))


def test_generator_words_refuse_other_bit_generators():
    """Only numpy's PCG64 has these words: any other bit generator draws through numpy."""
    assert pcg64.generator_words(np.random.Generator(np.random.MT19937(0))) is None
    assert pcg64.generator_words(np.random.Generator(np.random.PCG64DXSM(0))) is None
