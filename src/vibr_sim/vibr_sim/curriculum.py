"""The distraction curriculum C0..C4 as data (SPEC section 3): how many background videos,
and the colour and camera scales alpha. The domains are nested: a domain with n videos uses
the first n videos of its split's list."""

from __future__ import annotations

from dataclasses import dataclass

SPLITS = ("train", "eval")


@dataclass(frozen=True)
class Domain:
    """One curriculum domain."""

    name: str
    num_videos: int       # background videos drawn from (0: plain DMC skybox)
    color_alpha: float    # body colours within +-alpha of the original (0: unchanged)
    camera_alpha: float   # camera motion scale (0: the task's own camera)


DOMAINS: dict[str, Domain] = {
    d.name: d
    for d in (
        Domain("C0", 0, 0.0, 0.0),
        Domain("C1", 2, 0.1, 0.0),
        Domain("C2", 4, 0.1, 0.1),
        Domain("C3", 8, 0.2, 0.2),
        Domain("C4", 50, 0.3, 0.3),
    )
}


def get_domain(name: str) -> Domain:
    """The domain called ``name``; an unknown name raises ValueError listing the valid ones."""
    try:
        return DOMAINS[name]
    except KeyError:
        raise ValueError(f"unknown domain {name!r}; valid domains: {', '.join(DOMAINS)}") from None


def check_split(split: str) -> str:
    """``split`` if it is one of SPLITS; otherwise ValueError listing them."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    return split


def domain_videos(split_videos: list[str], domain: Domain) -> list[str]:
    """The videos a domain plays: the first ``num_videos`` of its split's list (all of them
    when the split has fewer, as DCS's hardest setting uses the whole split)."""
    return list(split_videos[: domain.num_videos])
