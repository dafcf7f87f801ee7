"""model.colour_skip (every pixel's colour joins its cell's backbone feature) and diagnostics/diag_colour.py (how far
a colour-only pixel rule goes in naming classes)."""
import numpy as np
import pytest
import torch

from ver_model.backbone import CNNBackbone, build_backbone
from ver_model.config import load_config


def _body_off(net: CNNBackbone) -> CNNBackbone:
    """The convolutional body's output forced to zero, so that only the colour skip reaches the projection."""
    for p in net.body.parameters():
        torch.nn.init.zeros_(p)
    return net


def test_the_colour_skip_gives_each_cell_exactly_its_own_pixels():
    torch.manual_seed(0)
    net = _body_off(CNNBackbone(16, stride=4, colour_skip=True)).eval()
    img = torch.rand(2, 3, 16, 24) * 255
    f = net(img)
    assert f.shape == (2, 16, 4, 6)
    img2 = img.clone()
    img2[1, :, 9, 14] = 255 - img2[1, :, 9, 14]              # one pixel of cell (2, 3) of the second view
    changed = (net(img2) - f).abs().sum(1) > 1e-5
    assert changed[1, 2, 3] and changed.sum() == 1
    # without the skip the zeroed body sees nothing of the images at all
    plain = _body_off(CNNBackbone(16, stride=4)).eval()
    assert torch.allclose(plain(img), plain(img2))


def test_the_colour_skip_joins_depth_input_and_refuses_sizes_it_cannot_split():
    net = CNNBackbone(8, stride=4, depth_input=True, colour_skip=True)
    assert net(torch.rand(1, 4, 8, 8) * 255).shape == (1, 8, 2, 2)
    assert net.proj.in_channels == net.body[-1][-3].out_channels + 3 * 16 == 64
    with pytest.raises(ValueError, match="multiple of model.backbone_stride 4"):
        net(torch.rand(1, 4, 10, 8))


def test_the_config_builds_it_for_the_cnn_only():
    m = load_config("tiny", ["model.colour_skip=true"]).model
    assert build_backbone(m).colour_skip
    m.backbone = "vit"
    with pytest.raises(ValueError, match="colour_skip needs backbone=cnn"):
        build_backbone(m)


def test_the_colour_rule_is_the_majority_class_of_each_bin(tmp_path):
    import h5py

    from ver_model import baselines as diag_colour

    red, green = (250, 10, 10), (10, 250, 10)
    rgb = np.zeros((1, 2, 3, 3), np.uint8)
    rgb[0, 0], rgb[0, 1] = red, green                           # a 1-view 2x3 image: red above, green below
    sem = np.array([[[11, 11, 0], [1, 1, 1]]], np.uint8)         # red: plant (11) twice, 0 once; green: wall
    for name in ("fit", "eval"):
        (tmp_path / name).mkdir()
        with h5py.File(tmp_path / name / "scan.h5", "w") as h:
            g = h.create_group("vp")
            g["rgb"], g["semantic"] = rgb, sem if name == "fit" else np.array([[[11, 1, 255], [1, 1, 1]]], np.uint8)
    rule = diag_colour.fit(diag_colour.views(tmp_path / "fit", 1), 8)
    assert rule[diag_colour.bin_index(np.array(red), 8)] == 11 and rule[diag_colour.bin_index(np.array(green), 8)] == 1
    assert rule[0] == 1                                          # a bin never seen: the most frequent class
    c = diag_colour.confusion(rule, diag_colour.views(tmp_path / "eval", 1), 8)
    assert c.sum() == 5 and c[11, 11] == 1 and c[1, 11] == 1 and c[1, 1] == 3     # 255 is not scored
