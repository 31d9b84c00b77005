"""Where the rl-zoo3 hyperparameter files (``zoo_configs/<algo>.yml``) live, in a checkout and in an installed wheel."""

from __future__ import annotations

from pathlib import Path

__all__ = ["config_dir", "config_file"]


def config_dir() -> Path:
    """The folder of the packaged ``<algo>.yml`` files (``zoo_configs/`` of the checkout for an editable install)."""
    checkout = Path(__file__).resolve().parents[2] / "zoo_configs"
    if checkout.is_dir():
        return checkout
    return Path(__file__).resolve().parents[1] / "zoo_configs"  # the wheel's sb3_hapi/zoo_configs/


def config_file(name: str) -> Path:
    """``name`` as a path if it exists, else the packaged ``<name>`` / ``<name>.yml`` (e.g. ``"hklspi_paper"``)."""
    given = Path(name)
    if given.exists() or given.parent != Path("."):
        return given
    stem = name if name.endswith((".yml", ".yaml")) else f"{name}.yml"
    packaged = config_dir() / stem
    return packaged if packaged.is_file() else given
