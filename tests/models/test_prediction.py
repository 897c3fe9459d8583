import torch

from fsnet.constants import CATEGORIES
from fsnet.models.prediction import symmetric_categories


def test_symmetric_categories_follow_the_nocs_rule_with_mugs_asymmetric():
    # Category indices 0..5; a mug's handle visibility is unknown at test time, so it counts as asymmetric.
    got = symmetric_categories(torch.tensor([5, 0, 1, 2, 3, 4]))
    assert got.tolist() == [False, True, True, False, True, False]
    assert CATEGORIES[5] == "mug"
