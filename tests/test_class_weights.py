"""Class weights of the occupancy (and 2D semantic) loss: MonoScene's 1 / log count and ENet's."""
import numpy as np
import torch


def test_class_frequency_weights_follow_monoscene():
    from ver_model.losses import class_frequency_weights, softmax_focal

    w = class_frequency_weights([1e6, 1e4, 100, 0])
    raw = 1 / np.log(np.array([1e6, 1e4, 100]) + 0.001)
    np.testing.assert_allclose(w[:3].numpy(), raw / raw.mean(), rtol=1e-5)
    assert w[3] == 1.0 and w[2] > w[1] > w[0]                                    # rarer classes weigh more
    logits = torch.randn(1, 3, 4, 4)
    target = torch.tensor([[[0, 0, 1, 2]] * 4])
    flat = softmax_focal(logits, target, 2.0, torch.ones(3))
    torch.testing.assert_close(flat, softmax_focal(logits, target, 2.0))


def test_class_enet_weights_follow_enet():
    from ver_model.losses import class_enet_weights

    counts = np.array([8e5, 1.5e5, 4e4, 1e4, 0])
    w = class_enet_weights(counts)
    raw = 1 / np.log(1.02 + counts[:4] / counts.sum())
    np.testing.assert_allclose(w[:4].numpy(), raw / raw.mean(), rtol=1e-5)
    assert w[4] == 1.0 and w[3] > w[2] > w[1] > w[0]
    assert w[3] / w[0] > 15                         # 1% of the labels weighs 20x the empty 80% (1/log: under 1.5x)


def test_class_enet_c_sets_the_strength():
    """A larger c is milder: the rare-to-common ratio falls between ENet's 1.02 and MonoScene's 1 / log count,
    and the bound 1 / ln c holds; c <= 1 is refused."""
    import pytest

    from ver_model.losses import class_enet_weights, class_frequency_weights

    counts = np.array([8e5, 1.5e5, 4e4, 1e3])
    ratio = {c: float(class_enet_weights(counts, c)[3] / class_enet_weights(counts, c)[0]) for c in (1.02, 1.1)}
    freq = class_frequency_weights(counts)
    assert float(freq[3] / freq[0]) < ratio[1.1] < ratio[1.02]
    raw = 1 / np.log(1.1 + counts / counts.sum())
    np.testing.assert_allclose(class_enet_weights(counts, 1.1).numpy(), raw / raw.mean(), rtol=1e-5)
    assert raw.max() < 1 / np.log(1.1)
    with pytest.raises(ValueError, match="enet_c"):
        class_enet_weights(counts, 1.0)
