"""ObjectClasses: the NOCS table equals fsnet.constants (and the cut radius its old formula); a BOP table takes
its sizes, diameters and symmetries from models_info.json."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsnet.constants import CATEGORIES, MEAN_SIZES_M, symmetric_by_category
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.points import PointConfig
from fsnet.formats.bop.models_info import ModelInfo


def test_the_nocs_table_is_the_constants():
    classes = ObjectClasses.nocs()
    assert classes.names == CATEGORIES and classes.ids == (1, 2, 3, 4, 5, 6)
    assert torch.equal(classes.mean_sizes(), torch.tensor([MEAN_SIZES_M[n] for n in CATEGORIES]))
    assert classes.circular_table(True) == symmetric_by_category(True)
    assert classes.circular_table(False) == symmetric_by_category(False)
    assert classes.group_size == 1 and classes.index_of(6) == 5
    cfg = PointConfig()
    for c, name in enumerate(CATEGORIES):  # the radius formula before the class table, bit for bit
        old = float(cfg.sphere_factor * torch.linalg.vector_norm(torch.tensor(MEAN_SIZES_M[name])))
        assert cfg.radius(c) == old == cfg.radius(c, classes)
    with pytest.raises(ValueError, match="class_id: expected one of"):
        classes.index_of(7)


def info(size, discrete=(), continuous=()):
    return ModelInfo(float(np.linalg.norm(size)), tuple(-0.5 * s for s in size), tuple(size), tuple(discrete),
                     tuple(continuous))


def test_a_bop_table_takes_sizes_and_symmetries_from_models_info():
    half_z = np.eye(4)
    half_z[:2, :2] = [[-0.9999996, 0.0008], [-0.0008, -0.9999996]]  # rounded as published files are
    infos = {1: info((60.0, 40.0, 50.0)), 10: info((40.0, 40.0, 30.0), discrete=[half_z]),
             11: info((30.0, 90.0, 30.0), continuous=[(np.array([0.0, -1.0, 0.0]), np.zeros(3))]),
             12: info((30.0, 30.0, 90.0), continuous=[(np.array([0.0, 0.0, 1.0]), np.zeros(3))])}
    classes = ObjectClasses.from_models_info(infos, [10, 1, 11, 12], continuous_steps=4)
    assert classes.names == ("obj_000010", "obj_000001", "obj_000011", "obj_000012")
    assert classes.ids == (10, 1, 11, 12) and classes.index_of(1) == 1
    np.testing.assert_allclose(classes.mean_size(1).numpy(), [0.06, 0.04, 0.05], rtol=1e-6)
    assert float(classes.diameter(1)) == pytest.approx(np.linalg.norm([0.06, 0.04, 0.05]))
    assert [c.symmetric for c in classes] == [True, False, True, True]
    assert classes.circular_table() == (False, False, True, False)  # continuous about (minus) y: circular
    assert classes.group_size == 4  # identity + 3 turns of the z symmetry (4 steps)
    g10 = classes.symmetry_group(0).double()
    assert torch.allclose(g10[1] @ g10[1].T, torch.eye(3, dtype=torch.float64), atol=1e-6)  # orthonormalised
    assert torch.equal(g10[2], torch.eye(3)) and torch.equal(classes.symmetry_group(1), torch.eye(3).expand(4, 3, 3))
    turns = classes.symmetry_group(3)
    assert torch.allclose(turns[2], torch.diag(torch.tensor([-1.0, -1.0, 1.0])), atol=1e-6)  # 180 degrees about z
    with pytest.raises(ValueError, match=r"objects \[7\] not in models_info.json"):
        ObjectClasses.from_models_info(infos, [7])


def test_the_plain_values_a_checkpoint_records_give_the_same_classes():
    half_z = np.diag([-1.0, -1.0, 1.0, 1.0])
    infos = {1: info((60.0, 40.0, 50.0)), 10: info((40.0, 40.0, 30.0), discrete=[half_z]),
             11: info((30.0, 90.0, 30.0), continuous=[(np.array([0.0, 1.0, 0.0]), np.zeros(3))])}
    for classes in (ObjectClasses.nocs(), ObjectClasses.from_models_info(infos, [10, 1, 11], continuous_steps=4)):
        plain = classes.to_plain()
        torch.save({"classes": plain}, "/dev/null")  # plain values: what weights_only loading accepts
        back = ObjectClasses.from_plain(plain)
        assert back.names == classes.names and back.ids == classes.ids
        assert torch.equal(back.mean_sizes(), classes.mean_sizes())
        assert back.circular_table() == classes.circular_table()
        assert back.circular_table(handle_visible=False) == classes.circular_table(handle_visible=False)
        assert [c.symmetric for c in back] == [c.symmetric for c in classes]
        assert torch.allclose(torch.stack([back.symmetry_group(i) for i in range(len(back))]),
                              torch.stack([classes.symmetry_group(i) for i in range(len(classes))]))
    with pytest.raises(ValueError, match=r"classes\[0\]: expected the fields"):
        ObjectClasses.from_plain([{"name": "a"}])
