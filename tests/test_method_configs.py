"""Method configurations: what every registered method builds at every profile is what the store
holds (tests/method_configs.py), to the Python type of each value, since the configs are hashed
into stage ids and kept in records and checkpoints."""
from __future__ import annotations


def test_every_method_builds_the_configs_the_store_holds():
    """Each method's config at each profile (its runner's, a sweep cell's resolved one, and with
    options in the forms sweep files give them) has the stored keys, in the stored order, with the
    stored values and types, and the stored identity. Where a change of the configs is meant, the
    runners' versions move and ``python -m tests.method_configs --write`` stores the new ones."""
    from tests.method_configs import differences, load, snapshot
    stored, now = load(), snapshot()
    diffs = differences(stored, now)
    assert not diffs, f"configs differ from tests/data/method_configs.json: {', '.join(diffs)}"
