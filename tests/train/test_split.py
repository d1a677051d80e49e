import hashlib

import pytest

from train.config import TrainError
from train.run import split


class Items:
    """Items keyed (episode_id, step), as the torch datasets key theirs."""

    def __init__(self, episodes, steps=3):
        self.keys = [(e, k) for e in episodes for k in range(steps)]

    def __len__(self):
        return len(self.keys)

    def key(self, i):
        return self.keys[i]

    def episode_key(self, eid):
        return (eid, eid)


def ids(n, salt):
    return [hashlib.sha256(f"{salt}-{i}".encode()).hexdigest()[:16] for i in range(n)]


def sides(items, fraction):
    train, val = split(items, items, fraction, None)
    return {items.key(i)[0] for i in train.indices}, {items.key(i)[0] for i in val.indices}


@pytest.mark.parametrize("n", [2, 3])
def test_few_episodes_keep_one_on_each_side_whatever_their_hashes(n):
    for salt in range(300):  # covers the hash holding out none and all of them
        items = Items(ids(n, salt))
        train, val = sides(items, 0.3)
        assert train and val and not train & val and train | val == set(ids(n, salt))


def test_many_episodes_split_near_the_fraction_by_whole_episodes():
    items = Items(ids(200, "many"))
    train, val = sides(items, 0.25)
    assert not train & val and 0.15 < len(val) / 200 < 0.35
    grown = Items(ids(200, "many") + ids(50, "more"))  # growing a dataset keeps old episodes where they were
    train2, val2 = sides(grown, 0.25)
    assert train <= train2 and val <= val2


def test_one_episode_trains_and_max_samples_caps_the_train_side():
    items = Items(ids(1, "one"), steps=5)
    train, _ = split(items, items, 0.3, None)
    assert len(train) == 5
    train, _ = split(items, items, 0.3, 2)
    assert len(train) == 2
    with pytest.raises(TrainError, match="training split is empty"):
        split(Items([]), Items([]), 0.3, None)
