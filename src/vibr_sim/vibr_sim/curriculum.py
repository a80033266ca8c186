"""The distraction curriculum C0..C4 as data: how many background videos, and the colour and
camera scales alpha. The domains are nested: a domain with n videos uses the first n videos of
its split's list.

The table is kept by columns, one per distraction scale, so that a new distraction is one
``Domain`` field and one line of ``COLUMNS``, and no existing line changes."""

from __future__ import annotations

from dataclasses import dataclass, fields

SPLITS = ("train", "eval")


@dataclass(frozen=True)
class Domain:
    """One curriculum domain: its name and one scale per distraction (0: that distraction off)."""

    name: str
    num_videos: int = 0         # background videos drawn from (0: plain DMC skybox)
    color_alpha: float = 0.0    # body colours within +-alpha of the original (0: unchanged)
    camera_alpha: float = 0.0   # camera motion scale (0: the task's own camera)


DOMAIN_NAMES = ("C0", "C1", "C2", "C3", "C4")

# One value per domain, in DOMAIN_NAMES order.
COLUMNS: dict[str, tuple[float, ...]] = {
    "num_videos": (0, 2, 4, 8, 50),
    "color_alpha": (0.0, 0.1, 0.1, 0.2, 0.3),
    "camera_alpha": (0.0, 0.0, 0.1, 0.2, 0.3),
}


def _domains(names: tuple[str, ...], columns: dict[str, tuple[float, ...]]) -> dict[str, Domain]:
    """The domains of a column table; ValueError for a column Domain lacks or of wrong length."""
    known = {f.name for f in fields(Domain)} - {"name"}
    for column, values in columns.items():
        if column not in known:
            raise ValueError(f"curriculum column {column!r} is not a Domain field ({', '.join(sorted(known))})")
        if len(values) != len(names):
            raise ValueError(f"curriculum column {column!r} has {len(values)} values for {len(names)} domains")
    return {name: Domain(name, **{c: v[i] for c, v in columns.items()}) for i, name in enumerate(names)}


DOMAINS: dict[str, Domain] = _domains(DOMAIN_NAMES, COLUMNS)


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
