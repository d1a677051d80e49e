"""The default simulated cell's perception, for tests that read images back from logs and datasets."""

import functools

from collect.compose import make_cell


@functools.cache
def default_perception():
    with make_cell() as cell:
        return cell.perception


def garment_mask(rgb):
    return default_perception().mask(rgb)
