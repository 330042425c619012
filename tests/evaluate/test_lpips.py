"""LPIPS without torchvision: weight loading, lookup, and the forward pass against a by-hand version."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.evaluate import lpips as lp

ALEX_SHAPES = {"features.0": (64, 3, 11, 11), "features.3": (192, 64, 5, 5), "features.6": (384, 192, 3, 3),
               "features.8": (256, 384, 3, 3), "features.10": (256, 256, 3, 3)}  # fmt: skip
CHANNELS = (64, 192, 384, 256, 256)


def _alex_state(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    state = {}
    for k, s in ALEX_SHAPES.items():
        fan_in = s[1] * s[2] * s[3]
        state[f"{k}.weight"] = torch.randn(s, generator=g) * (2.0 / fan_in) ** 0.5
        state[f"{k}.bias"] = 0.01 * torch.randn(s[0], generator=g)
    # torchvision's file also holds the classifier, which LPIPS ignores
    state["classifier.1.weight"] = torch.zeros(8, 9216)
    state["classifier.1.bias"] = torch.zeros(8)
    return state


def _lin_state(seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {f"lin{k}.model.1.weight": torch.rand(1, c, 1, 1, generator=g) / c for k, c in enumerate(CHANNELS)}


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny convolutions: one thread avoids thread hand-off costs on a busy machine; restored after."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def weights(tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / lp.ALEXNET_FILE, tmp_path / lp.LIN_FILE
    torch.save(_alex_state(), a)
    torch.save(_lin_state(), b)
    return a, b


@pytest.fixture
def no_weights_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every place find_lpips_weights looks is an empty tmp folder."""
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("ASYNCEVGS_LPIPS_DIR", str(empty))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(lp, "_lpips_package_dir", lambda: None)
    return tmp_path


def _images(seed: int = 0, b: int = 2, h: int = 36, w: int = 40) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), torch.rand(b, 3, h, w, generator=g)


def _by_hand(alex: dict, lin: dict, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)

    def feats(t):
        t = ((2 * t - 1) - shift) / scale
        c = lambda t, k, **kw: F.relu(F.conv2d(t, alex[f"features.{k}.weight"], alex[f"features.{k}.bias"], **kw))  # noqa: E731
        r1 = c(t, 0, stride=4, padding=2)
        r2 = c(F.max_pool2d(r1, 3, 2), 3, padding=2)
        r3 = c(F.max_pool2d(r2, 3, 2), 6, padding=1)
        r4 = c(r3, 8, padding=1)
        return [r1, r2, r3, r4, c(r4, 10, padding=1)]

    total = 0
    for k, (a, b) in enumerate(zip(feats(x), feats(y), strict=True)):
        na = a / (a.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        nb = b / (b.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        total = total + F.conv2d((na - nb) ** 2, lin[f"lin{k}.model.1.weight"]).mean(dim=(1, 2, 3))
    return total


def test_alexnet_keys_match_torchvision() -> None:
    keys = set(lp.AlexNetFeatures().state_dict())
    assert keys == {f"{k}.{n}" for k in ALEX_SHAPES for n in ("weight", "bias")}


def test_loads_and_matches_by_hand(weights: tuple[Path, Path]) -> None:
    model, reason = lp.load_lpips(*weights)
    assert reason is None and isinstance(model, lp.LPIPS) and not model.training
    x, y = _images()
    with torch.no_grad():
        d = model(x, y)
    assert d.shape == (2,)
    torch.testing.assert_close(d, _by_hand(_alex_state(), _lin_state(), x, y))
    assert (d > 0).all()
    torch.testing.assert_close(model(x, x.clone()), torch.zeros(2), atol=1e-7, rtol=0)


def test_gradient_reaches_inputs(weights: tuple[Path, Path]) -> None:
    model, _ = lp.load_lpips(*weights)
    x, y = _images(b=1)
    x.requires_grad_(True)
    model(x, y).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in model.parameters())


def test_lpips_value_on_display_images(weights: tuple[Path, Path]) -> None:
    model, _ = lp.load_lpips(*weights)
    rng = np.random.default_rng(0)
    a = rng.random((36, 40, 3))
    b = np.clip(a + 0.2 * rng.standard_normal(a.shape), 0, 1)
    v = lp.lpips_value(model, a, b)
    assert isinstance(v, float) and v > 0
    assert lp.lpips_value(model, a, a) == pytest.approx(0.0, abs=1e-7)
    # out-of-range values are clipped first; torch inputs work too
    assert lp.lpips_value(model, torch.from_numpy(a + 0.0), np.where(b >= 1, 1.5, np.where(b <= 0, -0.3, b))) == pytest.approx(
        v, abs=1e-6
    )
    assert lp.lpips_value(model, a[..., 0], b[..., 0]) > 0  # gray repeated to 3 channels
    with pytest.raises(ShapeError, match="31"):
        lp.lpips_value(model, a[:20], b[:20])
    with pytest.raises(ShapeError):
        lp.lpips_value(model, a, b[:, :39])


def test_found_through_env_dir(weights: tuple[Path, Path], no_weights_env: Path, monkeypatch) -> None:
    monkeypatch.setenv("ASYNCEVGS_LPIPS_DIR", str(weights[0].parent))
    assert lp.find_lpips_weights() == (weights[0], weights[1], "")
    model, reason = lp.load_lpips()
    assert model is not None and reason is None


def test_found_through_torch_hub_and_lpips_package(weights: tuple[Path, Path], no_weights_env: Path, monkeypatch) -> None:
    hub = no_weights_env / "torch" / "hub" / "checkpoints"
    hub.mkdir(parents=True)
    weights[0].rename(hub / lp.ALEXNET_FILE)
    pkg = no_weights_env / "site" / "lpips"
    (pkg / "weights" / "v0.1").mkdir(parents=True)
    weights[1].rename(pkg / "weights" / "v0.1" / lp.LIN_FILE)
    monkeypatch.setattr(lp, "_lpips_package_dir", lambda: pkg)
    alex, lin, reason = lp.find_lpips_weights()
    assert (alex, lin, reason) == (hub / lp.ALEXNET_FILE, pkg / "weights" / "v0.1" / lp.LIN_FILE, "")
    monkeypatch.delenv("TORCH_HOME")
    home_hub = no_weights_env / "home" / ".cache" / "torch" / "hub" / "checkpoints"
    home_hub.mkdir(parents=True)
    (hub / lp.ALEXNET_FILE).rename(home_hub / lp.ALEXNET_FILE)
    assert lp.find_lpips_weights()[0] == home_hub / lp.ALEXNET_FILE


def test_missing_weights_give_none_and_reason(no_weights_env: Path) -> None:
    alex, lin, reason = lp.find_lpips_weights()
    assert alex is None and lin is None
    assert lp.ALEXNET_FILE in reason and lp.LIN_FILE in reason and "ASYNCEVGS_LPIPS_DIR" in reason
    model, why = lp.load_lpips()
    assert model is None and why == reason


def test_missing_one_file(weights: tuple[Path, Path], no_weights_env: Path) -> None:
    model, why = lp.load_lpips(alex_path=weights[0])
    assert model is None and why.startswith(f"LPIPS weights not found: {lp.LIN_FILE} (looked in ")


def test_bad_files_raise_input_error_naming_them(weights: tuple[Path, Path], tmp_path: Path) -> None:
    alex, lin = weights
    with pytest.raises(InputError, match="no such file"):
        lp.load_lpips(tmp_path / "nope.pth", lin)
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(InputError) as e:
        lp.load_lpips(garbage, lin)
    assert e.value.path == str(garbage)
    with pytest.raises(InputError, match="keys") as e:  # the two files swapped
        lp.load_lpips(lin, alex)
    assert e.value.path == str(lin)

    state = _alex_state()
    state["features.3.weight"] = torch.zeros(192, 64, 3, 3)
    bad = tmp_path / "bad_shape.pth"
    torch.save(state, bad)
    with pytest.raises(InputError, match=r"features\.3\.weight has shape") as e:
        lp.load_lpips(bad, lin)
    assert e.value.path == str(bad)

    lin_state = _lin_state()
    del lin_state["lin4.model.1.weight"]
    lin_state["lin4.model.0.weight"] = torch.zeros(1, 256, 1, 1)
    bad_lin = tmp_path / "bad_lin.pth"
    torch.save(lin_state, bad_lin)
    with pytest.raises(InputError, match=r"missing \['lin4\.model\.1\.weight'\]"):
        lp.load_lpips(alex, bad_lin)

    not_dict = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], not_dict)
    with pytest.raises(InputError, match="state dict"):
        lp.load_lpips(alex, not_dict)


def test_forward_shape_errors(weights: tuple[Path, Path]) -> None:
    model, _ = lp.load_lpips(*weights)
    x, y = _images()
    with pytest.raises(ShapeError):
        model(x, y[:1])
    with pytest.raises(ShapeError):
        model(x[:, :1], y[:, :1])
    with pytest.raises(ShapeError, match="31"):
        model(x[..., :30], y[..., :30])
