"""A bounded run of the seeded mutation fuzzer (facegeo.testing.fuzz) over every file reader.

One worker process (under a 1 GiB address-space budget) runs all targets in turn; about 20 s on
one core. The long run is ``python scripts/fuzz_readers.py --inputs 100000``.
"""

import pytest

from facegeo.errors import InputError
from facegeo.testing import fuzz

OWNED_INPUTS = 200  # per reader hardened on this branch: 11 x 200 = 2200 inputs
FOREIGN_INPUTS = 80  # per reader still to be fixed (mesh, landmark files, .flo, corpus)


@pytest.fixture(scope="module")
def report():
    counts = {**dict.fromkeys(fuzz.OWNED, OWNED_INPUTS), **dict.fromkeys(fuzz.FOREIGN, FOREIGN_INPUTS),
              "selftest_memory": 1, "selftest_crash": 2}  # last: the harness's own checks
    r = fuzz.run_fuzz(list(counts), counts, seed=20261216, hang_s=20.0)
    print("\n" + r.table())
    return r


def _describe(failures):
    return "\n".join(f"{sig}: {len(fs)} x, e.g. input {fs[0].index}: {fs[0].message[:160]}"
                     for sig, fs in fuzz.FuzzReport(0, failures=failures).distinct().items())


def test_fuzz_owned_readers_answer_only_with_facegeo_errors(report):
    for t in fuzz.OWNED:
        if t == "video" and report.tried[t] == 0:
            continue  # an OpenCV build without a video writer gives the target no seed
        assert report.tried[t] == OWNED_INPUTS, t
        assert report.accepted[t] > 0 and sum(report.refused[t].values()) > OWNED_INPUTS // 4, t  # both paths run
    bad = report.failures_of(fuzz.OWNED)
    assert not bad, _describe(bad)


def test_fuzz_foreign_readers_answer_only_with_facegeo_errors(report):
    for t in fuzz.FOREIGN:
        assert report.tried[t] == FOREIGN_INPUTS, t
    bad = report.failures_of(fuzz.FOREIGN)
    assert not bad, _describe(bad)


def test_inputs_are_reproducible_and_varied():
    seeds = fuzz.make_seeds()
    for t in ("image_png", "model_npz", "sfm_mapping", "corpus"):
        a, b = fuzz.make_input(seeds, t, 7, 11), fuzz.make_input(seeds, t, 7, 11)
        assert a.files == b.files and a.mutated == b.mutated
        variants = {fuzz.make_input(seeds, t, 7, i).files[fuzz.make_input(seeds, t, 7, i).mutated] for i in range(40)}
        assert len(variants) > 30, t
        originals = {d for s in seeds[t] for d in s.files.values()}
        assert not variants <= originals


def test_harness_classifies_outcomes(tmp_path, monkeypatch):
    """A planted reader that raises a built-in error, breaks its contract or refuses properly."""
    calls = {"n": 0}

    def planted(folder, name):
        calls["n"] += 1
        data = (folder / name).read_bytes()
        if len(data) % 3 == 0:
            raise ValueError("planted")
        if len(data) % 3 == 1:
            fuzz._check(False, "planted contract")
        raise InputError(f"{folder / name}: refused")
    monkeypatch.setitem(fuzz.TARGETS, "planted", fuzz.Target("planted", "planted", planted, "binary", False))
    outcomes = []
    for n in (3, 4, 5):
        inp = fuzz.FuzzInput("planted", 0, {"x.bin": b"a" * n}, "x.bin", "x.bin")
        outcome, exc = fuzz._run_one(inp, tmp_path, 5.0)
        outcomes.append((outcome, type(exc).__name__))
    assert outcomes == [("failed", "ValueError"), ("failed", "ContractViolation"), ("refused", "InputError")]
    assert calls["n"] == 3


def test_harness_catches_memory_blowups_and_crashes(report):
    kinds = [(f.target, f.type) for f in report.failures if f.target.startswith("selftest")]
    assert kinds.count(("selftest_memory", "MemoryError")) == 1  # 3 GiB asked, 1 GiB allowed
    assert kinds.count(("selftest_crash", "WorkerDied")) == 2  # each crash recorded, worker restarted
    assert report.tried["selftest_crash"] == 2 and all(f.data for f in report.failures)
