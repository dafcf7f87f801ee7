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


def _focal(p, gamma=2.0):
    return -((1 - p) ** gamma) * np.log(p)


def test_the_split_loss_is_occupancy_then_class_among_the_occupied():
    """model.occupancy_split: a binary focal term over every labelled cell (p_occ = 1 - p_empty), unweighted, plus
    the class term among the occupied classes over the occupied cells, weighted; computed here by hand."""
    from ver_model.losses import split_occupancy_focal
    from ver_sim.categories import IGNORE

    torch.manual_seed(0)
    logits = torch.randn(1, 4, 3, 3)
    target = torch.tensor([[[0, 0, 1], [2, 3, 3], [IGNORE, 0, 1]]])
    weights = torch.tensor([0.0, 1.0, 2.0, 5.0])
    p = torch.softmax(logits, 1)[0].numpy()
    q = torch.softmax(logits[:, 1:], 1)[0].numpy()
    t = target[0].numpy()
    valid, occ = t != IGNORE, (t > 0) & (t != IGNORE)
    geometry = np.mean([_focal(p[0][i, j] if t[i, j] == 0 else 1 - p[0][i, j]) for i, j in zip(*np.nonzero(valid))])
    cells = list(zip(*np.nonzero(occ)))
    w = np.array([weights[t[i, j]] for i, j in cells])
    cls = (w * np.array([_focal(q[t[i, j] - 1][i, j]) for i, j in cells])).sum() / w.sum()
    got = split_occupancy_focal(logits, target, 2.0, weights)
    np.testing.assert_allclose(float(got), geometry + cls, rtol=1e-5)
    # the weights reach the class term only: an empty cell's gradient is the same under any weights
    def empty_cell_grad(loss_fn, wts):
        lg = logits.clone().requires_grad_(True)
        loss_fn(lg, target, 2.0, wts).backward()
        return lg.grad[0, :, 0, 0]

    other = torch.tensor([1.0, 9.0, 1.0, 1.0])
    torch.testing.assert_close(empty_cell_grad(split_occupancy_focal, weights),
                               empty_cell_grad(split_occupancy_focal, other))
    # with the joint loss, the class weights do change what an empty cell weighs
    from ver_model.losses import softmax_focal
    joint = torch.tensor([1.0, 1.0, 2.0, 5.0])
    assert (empty_cell_grad(softmax_focal, joint) - empty_cell_grad(softmax_focal, other)).abs().max() > 1e-4

def test_a_split_model_calls_a_cell_occupied_where_p_occ_is_above_a_half():
    """The decision of a split model: empty where p_empty >= 0.5, else the class most likely among the occupied;
    the joint argmax calls a cell empty whenever no single class beats p_empty."""
    from ver_model.losses import occupancy_classes

    probs = torch.tensor([[0.25, 0.05, 0.05, 0.45, 0.2],    # occupied, class 3 (both rules)
                          [0.4, 0.15, 0.15, 0.2, 0.1],      # occupied (p_occ 0.6): joint says empty, split class 3
                          [0.6, 0.1, 0.1, 0.1, 0.1]])       # empty under both
    logits = probs.log().T[None, :, :, None]                # (1, 5, 3, 1)
    assert occupancy_classes(logits)[0, :, 0].tolist() == [3, 0, 0]
    assert occupancy_classes(logits, split=True)[0, :, 0].tolist() == [3, 3, 0]
    # any model read in two stages at a threshold the user names; the threshold must be a probability
    assert occupancy_classes(logits, occupied_above=0.3)[0, :, 0].tolist() == [3, 3, 1]     # a tie: the first
    assert occupancy_classes(logits, split=True, occupied_above=0.7)[0, :, 0].tolist() == [3, 0, 0]
    import pytest
    with pytest.raises(ValueError, match="occupied_above"):
        occupancy_classes(logits, occupied_above=1.0)


def _mean_iou_present(pred: np.ndarray, t: np.ndarray, k: int) -> float:
    from ver_sim.categories import IGNORE
    valid = t != IGNORE
    ious = [((pred == c) & (t == c) & valid).sum() / (((pred == c) | (t == c)) & valid).sum()
            for c in range(k) if ((t == c) & valid).any()]
    return float(np.mean(ious))


def test_the_lovasz_term_is_one_minus_the_iou_at_one_hot_predictions_and_descends_towards_it():
    """loss.lovasz: the Lovasz extension of 1 - IoU (Berman et al. 2018) is exact where the prediction is one-hot,
    so at confident logits it equals 1 - the mean IoU over the classes present (IGNORE cells left out, a class only
    predicted not counted); gradient steps on it from random logits raise the mean IoU of the argmax."""
    from ver_model.losses import lovasz_softmax, occupancy_loss
    from ver_sim.categories import IGNORE

    rng = np.random.default_rng(0)
    k = 5
    t = rng.choice([0, 0, 0, 1, 2, 3], size=(2, 6, 7))                         # class 4 absent from the labels
    t[0, 0, :3] = IGNORE
    pred = np.where(rng.random(t.shape) < 0.6, np.where(t == IGNORE, 0, t), rng.integers(0, k, t.shape))
    logits = 50.0 * torch.nn.functional.one_hot(torch.as_tensor(pred), k).movedim(-1, 1).float()
    target = torch.as_tensor(t)
    got = float(lovasz_softmax(logits, target))
    np.testing.assert_allclose(got, 1 - _mean_iou_present(pred, t, k), rtol=1e-5)
    assert 0.05 < got < 0.95                                                    # a case with errors, not a trivial one
    right = 50.0 * torch.nn.functional.one_hot(torch.as_tensor(np.where(t == IGNORE, 0, t)), k).movedim(-1, 1).float()
    assert float(lovasz_softmax(right, target)) < 1e-6

    torch.manual_seed(0)
    x = torch.randn(2, k, 6, 7, requires_grad=True)
    before = _mean_iou_present(x.argmax(1).numpy(), t, k)
    opt = torch.optim.SGD([x], lr=20.0)
    for _ in range(200):
        opt.zero_grad()
        lovasz_softmax(x, target).backward()
        opt.step()
    assert _mean_iou_present(x.detach().argmax(1).numpy(), t, k) > max(before + 0.4, 0.9)

    # in the occupancy loss it is added at its weight, and a negative weight is refused by name
    base = occupancy_loss([x.detach()], [target], 2.0, split=True)
    both = occupancy_loss([x.detach()], [target], 2.0, split=True, lovasz=0.5)
    torch.testing.assert_close(both - base, 0.5 * lovasz_softmax(x.detach(), target))
    import pytest
    with pytest.raises(ValueError, match="loss.lovasz"):
        occupancy_loss([x.detach()], [target], 2.0, lovasz=-1.0)


def test_the_class_lovasz_term_is_the_iou_of_the_occupied_classes_among_the_occupied_cells():
    """loss.lovasz_class: the Lovasz extension over q (the class among the occupied ones) on the cells labelled
    occupied alone: at one-hot predictions it is 1 - the mean IoU of the occupied classes present, counted over the
    occupied cells only (an empty cell called a class is not its error; the empty logit plays no part)."""
    from ver_model.losses import lovasz_softmax_occupied, occupancy_loss
    from ver_sim.categories import IGNORE

    rng = np.random.default_rng(1)
    k = 5
    t = rng.choice([0, 0, 1, 2, 3, 4], size=(2, 6, 7))
    t[1, 0, :3] = IGNORE
    pred = np.where(rng.random(t.shape) < 0.6, np.where(t == IGNORE, 1, t), rng.integers(1, k, t.shape))
    pred = np.maximum(pred, 1)                                                  # the class part names a class
    logits = 50.0 * torch.nn.functional.one_hot(torch.as_tensor(pred), k).movedim(-1, 1).float()
    logits[:, 0] = 200.0 * torch.as_tensor(t == 0)                              # empty cells: out of the term
    target = torch.as_tensor(t)
    occ = (t != IGNORE) & (t > 0)
    want = 1 - _mean_iou_present(np.where(occ, pred, 0)[occ], t[occ], k)
    got = float(lovasz_softmax_occupied(logits, target))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert 0.05 < got < 0.95
    # the empty logit is not read: moving it changes nothing
    moved = logits.clone()
    moved[:, 0] = -30.0
    torch.testing.assert_close(lovasz_softmax_occupied(moved, target), lovasz_softmax_occupied(logits, target))
    # no occupied cell: zero, with a gradient
    x = torch.randn(1, k, 3, 3, requires_grad=True)
    zero = lovasz_softmax_occupied(x, torch.zeros(1, 3, 3, dtype=torch.long))
    zero.backward()
    assert float(zero.detach()) == 0.0 and x.grad is not None
    # inside the occupancy loss at its weight; a negative weight refused by name
    y = torch.randn(2, k, 6, 7)
    base = occupancy_loss([y], [target], 2.0, split=True)
    both = occupancy_loss([y], [target], 2.0, split=True, lovasz_class=0.5)
    torch.testing.assert_close(both - base, 0.5 * lovasz_softmax_occupied(y, target))
    import pytest
    with pytest.raises(ValueError, match="loss.lovasz_class"):
        occupancy_loss([y], [target], 2.0, lovasz_class=-1.0)


def test_the_unobserved_weight_scales_the_cells_no_view_reaches():
    """loss.unobserved_weight through VERPerception._cell_weights: at 1 no weights (the old loss, bit for bit); at 0
    both focal losses equal the loss with every unobserved cell's label ignored (the observed cells alone, Occ3D's
    camera-mask training); at 0.5 the unobserved cells' share of the mean halves against the observed ones'; a
    batch without masks and a negative weight are refused by name."""
    import pytest

    from ver_model.config import load_config
    from ver_model.losses import occupancy_loss
    from ver_model.perception import VERPerception
    from ver_sim.categories import IGNORE
    from ver_sim.fusion import OBSERVED, OCCLUDED, OUTSIDE

    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 17, 2, 3, 3, generator=g)
    target = torch.randint(0, 17, (2, 2, 3, 3), generator=g)
    target[0, 0, 0, 0] = IGNORE
    vis = torch.tensor([OBSERVED, OCCLUDED, OUTSIDE], dtype=torch.uint8).repeat(12)[:36].view(2, 2, 3, 3)
    masked = torch.where(vis == OBSERVED, target, torch.full_like(target, IGNORE))
    cw = torch.rand(17, generator=g) + 0.5
    model = VERPerception(load_config("tiny"))
    batch = {"visibility": [vis]}
    for split in (False, True):
        def loss(weight, t=target):
            model.cfg.loss.unobserved_weight = weight
            return occupancy_loss([logits], [t], 2.0, class_weights=cw, split=split,
                                  cell_weights=model._cell_weights(batch, [0]))
        model.cfg.loss.unobserved_weight = 1.0
        assert model._cell_weights(batch, [0]) is None
        torch.testing.assert_close(loss(0.0), loss(1.0, masked))
        half, full, obs = loss(0.5), loss(1.0), loss(0.0)
        assert not torch.isclose(half, full) and not torch.isclose(half, obs)
        if not split:           # one weighted mean: (n_o L_o + a n_u L_u) / (n_o + a n_u), n the class weights' sums
            unseen = torch.where(vis != OBSERVED, target, torch.full_like(target, IGNORE))
            n_o, n_u = (cw[t[t != IGNORE]].sum() for t in (masked, unseen))
            torch.testing.assert_close(half, (n_o * obs + 0.5 * n_u * loss(1.0, unseen)) / (n_o + 0.5 * n_u))
    model.cfg.loss.unobserved_weight = 0.5
    w = model._cell_weights(batch, [0])[0]
    assert w.dtype == torch.float32 and set(w.unique().tolist()) == {0.5, 1.0} and bool((w[vis == OBSERVED] == 1).all())
    with pytest.raises(ValueError, match="visibility masks"):
        model._cell_weights({"visibility": None}, [0])
    model.cfg.loss.unobserved_weight = -1.0
    with pytest.raises(ValueError, match="loss.unobserved_weight"):
        model._cell_weights(batch, [0])
