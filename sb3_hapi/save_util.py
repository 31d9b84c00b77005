"""Atomic saves and validated loads of the HAPI algorithms' ``.zip`` files."""

from __future__ import annotations

import io
import os
import pathlib
import secrets
import warnings
import zipfile
import zlib
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.save_util import load_from_zip_file

from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.policies import HAPIPolicy

__all__ = ["atomic_write", "check_same_spaces", "read_model_bytes", "saved_data"]


def atomic_write(path: str | pathlib.Path, write: Callable[[io.BufferedIOBase], None]) -> pathlib.Path:
    """Run ``write(handle)`` on a temporary file beside ``path``, then rename it over ``path`` (``.zip`` added as SB3 does).

    A crash or an interrupt during the write leaves any previous file at ``path`` intact.
    """
    target = pathlib.Path(path)
    if target.suffix == "":
        target = target.with_suffix(".zip")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
    try:
        # os.open applies the umask, so the saved file gets the permissions a plain open() would give it.
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "wb") as handle:
            write(handle)  # type: ignore[arg-type]
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


def read_model_bytes(path: str | pathlib.Path | io.BufferedIOBase) -> bytes:
    """The bytes of a saved model; a path without the file tries ``path + ".zip"`` as SB3 does."""
    if not isinstance(path, str | pathlib.Path):
        return path.read()
    candidate = pathlib.Path(path)
    if not candidate.exists() and pathlib.Path(f"{path}.zip").exists():
        candidate = pathlib.Path(f"{path}.zip")
    if not candidate.exists():
        also = "" if str(path).endswith(".zip") else f" (nor at {path}.zip)"
        raise FileNotFoundError(f"no saved model at {path}{also}: pass the path given to save()")
    return candidate.read_bytes()


def saved_data(raw: bytes, path: Any, cls: type, attributes: tuple[str, ...], hierarchical: bool,
               custom_objects: dict[str, Any] | None = None) -> dict[str, Any]:
    """The saved class attributes of a model of ``cls``, validated; a ValueError saying why ``raw`` is not one."""

    def invalid(reason: str) -> ValueError:
        return ValueError(f"{path} is not a valid saved {cls.__name__} model: {reason}. Pass a .zip written by "
                          f"{cls.__name__}.save()")

    problem = zip_problem(raw)
    if problem is not None:
        raise invalid(f"it is not a readable zip archive ({problem})")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            data, _, _ = load_from_zip_file(io.BytesIO(raw), device="cpu", custom_objects=custom_objects)
        except Exception as error:  # any failure to parse it (JSON, pickle, torch) means it is no usable model
            raise invalid(f"{type(error).__name__}: {error}") from error
    # SB3 only warns when an attribute cannot be unpickled and then loads a model without it; other warnings
    # come again from SB3's own parse in load().
    for caught_warning in caught:
        message = str(caught_warning.message)
        if message.startswith("Could not deserialize object"):
            key = message.removeprefix("Could not deserialize object ").split(".")[0]
            reason = message.splitlines()[-1].removeprefix("Exception: ")
            raise invalid(f"its {key!r} cannot be unpickled ({reason}): the file is corrupted or was saved by an "
                          "incompatible version of sb3-hapi")
    if data is None:
        raise invalid("it holds no 'data' entry (a zip file, but not an SB3 model)")
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, HAPIPolicy)):
        name = getattr(policy_class, "__name__", repr(policy_class))
        raise invalid(f"it holds a {name} policy, so it was saved by another algorithm; load it with that class")
    missing = [key for key in ("observation_space", "action_space", "tree", *attributes) if key not in data]
    if missing:
        raise invalid(f"it lacks {missing} (saved by another sb3-hapi algorithm, or corrupted)")
    if data["tree"] is not None and not isinstance(data["tree"], DecompositionTree):
        raise invalid(f"its 'tree' is a {type(data['tree']).__name__}, not a DecompositionTree")
    if (data.get("hierarchy") is not None) != hierarchical:
        kind = "hierarchical" if hierarchical else "flat"
        raise invalid(f"it holds a {'flat' if hierarchical else 'hierarchical'} model, not a {kind} one; load it "
                      "with the class that saved it (LSPI/KLSPI are flat, HLSPI/HKLSPI hierarchical)")
    return data


def zip_problem(raw: bytes) -> str | None:
    """Why ``raw`` is not a readable zip archive (every entry read and CRC-checked), or ``None`` when it is one."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError) as error:
        # NotImplementedError: a corrupted header naming an unknown compression method
        return f"{type(error).__name__}: {error}"
    return None if bad is None else f"its entry {bad!r} fails its CRC check"


def check_same_spaces(data: dict[str, Any], env: Any, path: Any) -> None:
    """Raise a ValueError when ``env``'s spaces differ from the saved model's."""
    for kind in ("observation", "action"):
        saved, given = data[f"{kind}_space"], getattr(env, f"{kind}_space")
        if saved != given:
            raise ValueError(f"env has {kind} space {given}, but the model in {path} was trained with {saved}: pass an env "
                             "with the same observation and action spaces, or load without env= to only predict")
