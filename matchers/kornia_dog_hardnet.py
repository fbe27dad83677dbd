"""DoG blobs with HardNet descriptors (``kornia.feature.DoGHardNet``).

HardNet is a learned descriptor: kornia downloads its weights on first use. This
matcher uses weights only from the torch hub cache and never downloads; without them
``bench list`` shows it unavailable with the file to fetch and where to put it.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlparse

from bench.registry import register
from matchers._kornia import KORNIA_CONF, KorniaMatcher


def _weights_path() -> tuple[Path, str]:
    """Where kornia caches HardNet's weights, and the first URL it would fetch them from."""
    import torch
    from kornia.feature import hardnet

    urls = hardnet.urls["liberty_aug"]
    url = urls[0] if isinstance(urls, list) else urls
    return Path(torch.hub.get_dir()) / "checkpoints" / Path(urlparse(url).path).name, url


@register("matcher", "kornia-dog-hardnet")
class KorniaDoGHardNet(KorniaMatcher):
    description = "kornia DoG + HardNet (learned descriptor: needs downloaded weights), ratio matching, F-RANSAC"
    default_conf = {"max_features": 2000, "upright": False, **KORNIA_CONF}

    @classmethod
    def availability(cls) -> str | None:
        reason = super().availability()
        if reason:
            return reason
        path, url = _weights_path()
        if not path.is_file():
            return (f"HardNet weights are not in the torch hub cache ({path}); this matcher never downloads. "
                    f"On a machine with network, fetch {url} to that path (or run kornia.feature.HardNet() once), "
                    "or use kornia-sift / kornia-hessian, which need no weights")
        return None

    def build(self):
        import kornia.feature as KF

        reason = self.availability()
        if reason:
            raise RuntimeError(reason)
        return KF.DoGHardNet(int(self.conf["max_features"]), upright=bool(self.conf["upright"]))
