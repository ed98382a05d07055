"""torch.hub entry points of depthnet, one per model name (`depthnet.models.MODELS`).

    model = torch.hub.load(REPO_DIR, "depthnet_b4", source="local", weights=None)

``weights=None`` gives a randomly initialised network (training mode, as `build_model`; keyword
overrides are ModelConfig fields); ``weights=PATH`` a trained one in eval mode, from a depthnet
checkpoint (``RUN/checkpoints/best.pt``) or a ``save_pretrained`` folder (config.json +
model.safetensors). ``map_location`` places it. Nothing is downloaded: REPO_DIR is a local clone
and the weights are local files (`depthnet.from_pretrained`).
"""

from depthnet.models import MODELS as _MODELS
from depthnet.models import build_model as _build_model
from depthnet.models.pretrained import from_pretrained as _from_pretrained

dependencies = ["torch", "numpy", "safetensors"]


def _hub_entry(name, weights=None, map_location="cpu", **overrides):
    """The ``torch.hub`` entry point `name`: a random-init ``build_model(name, **overrides)`` for
    ``weights=None`` (nothing is downloaded), else the network of `weights` (a checkpoint ``.pt``
    or a ``save_pretrained`` folder, eval mode), which must hold a `name` network."""
    if name not in _MODELS:
        raise ValueError(f"unknown model name {name!r}; available: {', '.join(_MODELS)}")
    if weights is None:
        return _build_model(name, **overrides).to(map_location)
    if overrides:
        raise ValueError(
            f"{name}: the network of weights={weights} is rebuilt from its own config; overrides "
            f"{sorted(overrides)} are only for weights=None"
        )
    model = _from_pretrained(weights, map_location=map_location)
    if model.config.name != name:
        raise ValueError(
            f"{weights} holds a {model.config.name} network, not {name}: "
            f"torch.hub.load(REPO_DIR, {model.config.name!r}, source='local', weights=...)"
        )
    return model


def _entry(name):
    def entry(weights=None, map_location="cpu", **overrides):
        return _hub_entry(name, weights=weights, map_location=map_location, **overrides)

    entry.__name__ = entry.__qualname__ = name
    entry.__doc__ = (
        f"{name}: weights=None (random init) or a checkpoint .pt / save_pretrained folder; "
        "map_location; ModelConfig overrides with weights=None."
    )
    return entry


depthnet_b0 = _entry("depthnet_b0")
depthnet_b1 = _entry("depthnet_b1")
depthnet_b2 = _entry("depthnet_b2")
depthnet_b3 = _entry("depthnet_b3")
depthnet_b4 = _entry("depthnet_b4")  # the network of the paper
depthnet_b5 = _entry("depthnet_b5")
glpdepth_b0 = _entry("glpdepth_b0")
glpdepth_b1 = _entry("glpdepth_b1")
glpdepth_b2 = _entry("glpdepth_b2")
glpdepth_b3 = _entry("glpdepth_b3")
glpdepth_b4 = _entry("glpdepth_b4")
glpdepth_b5 = _entry("glpdepth_b5")
