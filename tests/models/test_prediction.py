import torch

from fsnet.constants import CATEGORIES
from fsnet.models.prediction import symmetric_categories


def test_symmetric_categories_follow_the_nocs_rule_with_mugs_asymmetric():
    # Category indices 0..5; a mug's handle visibility is unknown at test time, so it counts as asymmetric.
    got = symmetric_categories(torch.tensor([5, 0, 1, 2, 3, 4]))
    assert got.tolist() == [False, True, True, False, True, False]
    assert CATEGORIES[5] == "mug"


def _outputs(n: int = 8) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(5)
    return {"green": torch.randn(n, 3, generator=g), "red": torch.randn(n, 3, generator=g),
            "translation": torch.zeros(n, 3), "size_residual": torch.zeros(n, 3)}


def _angle(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return torch.acos(torch.nn.functional.cosine_similarity(u, v, dim=-1).clamp(-1, 1))


def test_green_weight_keeps_the_trusted_axis_closer():
    import pytest

    from fsnet.models.prediction import predict_pose

    outputs, category, mean_size = _outputs(), torch.full((8,), 2), torch.ones(8, 3)  # camera: asymmetric
    plain = predict_pose(outputs, category, mean_size)["R"]
    assert torch.equal(predict_pose(outputs, category, mean_size, green_weight=0.5)["R"], plain)
    for method in ("svd", "orthogonal"):
        trusted = predict_pose(outputs, category, mean_size, method, green_weight=0.9)["R"]
        assert (_angle(trusted[:, :, 1], outputs["green"]) < _angle(plain[:, :, 1], outputs["green"])).all()
    for bad in (0.0, 1.0, -0.1, True, "0.7"):
        with pytest.raises(ValueError, match="rotation_green_weight: expected a number strictly between 0 and 1"):
            predict_pose(outputs, category, mean_size, green_weight=bad)
