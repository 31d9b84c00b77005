"""Atomic saves and validated loads of the HAPI algorithms' ``.zip`` files."""

from __future__ import annotations

import glob
import io
import os
import pathlib
import re
import secrets
import stat
import time
import warnings
import zipfile
import zlib
from collections.abc import Callable
from typing import Any

import stable_baselines3
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_hapi._version import __version__
from sb3_hapi.arguments import HIERARCHY_ARGUMENTS, hyperparameter_names, plain, validate
from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.core.validation import warn_at_caller
from sb3_hapi.policies import HAPIPolicy

try:  # POSIX advisory locks tell a write under way from a killed one's leftover
    import fcntl
except ImportError:  # pragma: no cover  (Windows)
    fcntl = None  # type: ignore[assignment]

__all__ = ["atomic_write", "check_same_spaces", "check_saved_values", "check_writable", "model_path", "read_model_bytes",
           "remove_leftovers", "save_figure_atomic", "saved_data", "saved_version_note", "write_text_atomic"]


#: A version number as SB3 writes it (``2.4.1``, ``2.5.0a1``, ``2.6.1.dev0+local``).
SB3_VERSION = r"\d+\.\d+(\.\d+)?[0-9A-Za-z.+-]*"
#: The temporary file of an atomic write to ``<name>``: ``.<name>.<12 hex digits>.tmp`` beside it.
TEMPORARY_NAME = r"\.{name}\.[0-9a-f]{{12}}\.tmp"
#: A temporary file younger than this may belong to a write still under way in another process (its lock is taken
#: a moment after it is created); an older one without a lock is a leftover of a killed write.
LEFTOVER_AGE_S = 5.0


def atomic_write(path: str | pathlib.Path, write: Callable[[io.BufferedIOBase], None]) -> pathlib.Path:
    """Run ``write(handle)`` on a temporary file beside ``path``, then rename it over ``path``; returns the path written.

    A crash or an interrupt during the write leaves any previous file at ``path`` intact. Overwriting keeps the old
    file's permission bits (a new file gets what ``open()`` would give it); a symbolic link is written through, to its
    target, and stays a link. Leftover temporary files of writes to the same target that were killed (``kill -9``
    leaves ``.<name>.<hex>.tmp``) are removed after a successful write.
    """
    target = pathlib.Path(os.path.realpath(path))  # through any symlinks: the link stays, its target gets the data
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
    try:
        # os.open applies the umask, so a new file gets the permissions a plain open() would give it.
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "wb") as handle:
            _lock(handle.fileno(), blocking=True)  # held until closed: a later write sees this one is alive
            write(handle)  # type: ignore[arg-type]
            handle.flush()
            if target.exists():
                os.chmod(tmp, stat.S_IMODE(target.stat().st_mode))
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    _fsync_directory(target.parent)  # the rename itself, durable
    remove_leftovers(target)
    return target


def _fsync_directory(directory: pathlib.Path) -> None:
    if not hasattr(os, "O_DIRECTORY"):  # pragma: no cover  (Windows: no directory handles)
        return
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text_atomic(path: str | pathlib.Path, text: str) -> pathlib.Path:
    """Write ``text`` (UTF-8) to ``path`` with :func:`atomic_write`: a reader sees the old file or the new one, whole."""
    data = text.encode("utf-8")

    def write(handle: io.BufferedIOBase) -> None:
        handle.write(data)

    return atomic_write(path, write)


def save_figure_atomic(figure: Any, path: str | pathlib.Path, **savefig_kwargs: Any) -> pathlib.Path:
    """``figure.savefig`` to ``path`` with :func:`atomic_write` (the format from the path's suffix, as savefig does)."""
    path = pathlib.Path(path)
    kwargs = {"format": path.suffix.lstrip(".") or None, **savefig_kwargs}
    return atomic_write(path, lambda handle: figure.savefig(handle, **kwargs))


def _lock(fd: int, *, blocking: bool) -> bool:
    """Take an exclusive advisory lock on ``fd`` (POSIX ``flock``); whether it was taken (always True without fcntl)."""
    if fcntl is None:  # pragma: no cover  (Windows: only the age tells a leftover)
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


def remove_leftovers(target: pathlib.Path, min_age_s: float = LEFTOVER_AGE_S) -> list[pathlib.Path]:
    """Remove the temporary files that killed writes to ``target`` left beside it; returns those removed.

    Only files named as :func:`atomic_write` names its temporary files for ``target`` (``.<name>.<12 hex>.tmp``),
    older than ``min_age_s`` and not locked by a write still under way, are removed.
    """
    pattern = re.compile(TEMPORARY_NAME.format(name=re.escape(target.name)))
    removed = []
    now = time.time()
    for candidate in target.parent.glob(f".{glob.escape(target.name)}.*.tmp"):
        if not pattern.fullmatch(candidate.name) or not candidate.is_file() or candidate.is_symlink():
            continue
        try:
            if now - candidate.stat().st_mtime < min_age_s:
                continue
            with open(candidate, "rb") as handle:
                if _lock(handle.fileno(), blocking=False):
                    candidate.unlink()
                    removed.append(candidate)
        except OSError:  # gone meanwhile, or not ours to remove: leave it
            continue
    return removed


def check_writable(path: str | pathlib.Path) -> pathlib.Path:
    """The file a save to ``path`` will write (``.zip`` added as SB3 does), or an OSError saying why it cannot be written.

    Creates the missing folders and a temporary file there (removed again), so a save at the end of a long run
    cannot fail for a folder that is missing, read-only or a file.
    """
    target = model_path(path)
    if target.is_dir():
        raise IsADirectoryError(f"{target} is a folder: pass a file path such as {target / 'model.zip'}")
    try:
        target = pathlib.Path(os.path.realpath(target))
        target.parent.mkdir(parents=True, exist_ok=True)
        probe = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        probe.unlink()
    except OSError as error:
        raise type(error)(f"cannot write {target}: {error.strerror or error}; pass a path in a writable folder") from error
    return target


def model_path(path: str | pathlib.Path) -> pathlib.Path:
    """The file SB3's ``save(path)`` writes: ``path``, with ``.zip`` added when it has no suffix."""
    target = pathlib.Path(path)
    return target.with_suffix(".zip") if target.suffix == "" else target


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
            data, params, _ = load_from_zip_file(io.BytesIO(raw), device="cpu", custom_objects=custom_objects)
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
    sb3_version = saved_sb3_version(raw)
    if sb3_version is None or not re.fullmatch(SB3_VERSION, sb3_version):
        what = ("it lacks the _stable_baselines3_version entry that SB3's save() writes" if sb3_version is None else
                f"its _stable_baselines3_version entry is {sb3_version[:40]!r}, not the version number SB3's save() "
                "writes")
        raise invalid(f"{what} (the file was edited or corrupted)")
    if sb3_version.split(".")[0] != stable_baselines3.__version__.split(".")[0]:
        warn_at_caller(f"the model in {path} was saved with stable-baselines3 {sb3_version}, this is "
                       f"{stable_baselines3.__version__}: another major version, whose saved format may differ")
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, HAPIPolicy)):
        name = getattr(policy_class, "__name__", repr(policy_class))
        raise invalid(f"it holds a {name} policy, so it was saved by another algorithm; load it with that class")
    if "policy" not in params:
        raise invalid("it lacks policy.pth, the policy's state that SB3's save() writes (the file was edited or is "
                      "incomplete)")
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


def saved_sb3_version(raw: bytes) -> str | None:
    """The stable-baselines3 version a model's zip records (its ``_stable_baselines3_version`` entry), if any."""
    with zipfile.ZipFile(io.BytesIO(raw)) as archive:
        if "_stable_baselines3_version" not in archive.namelist():
            return None
        return archive.read("_stable_baselines3_version").decode("utf-8", errors="replace").strip()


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


def check_saved_values(cls: Any, path: Any, values: dict[str, Any], hierarchy: HierarchyConfig | None) -> None:
    """Raise a ValueError when a value the file holds fails ``cls``'s constructor check (the file was edited)."""
    saved = {**values, **({name: vars(hierarchy)[name] for name in HIERARCHY_ARGUMENTS if name in vars(hierarchy)}
                          if hierarchy is not None else {})}
    for name, value in saved.items():
        try:
            if name in HIERARCHY_ARGUMENTS:
                assert hierarchy is not None
                hierarchy.replace(**{name: value})  # unpickling skipped the config's checks
            else:
                cls.validate_hyperparameters({name: value}, {"hierarchy": None})
        except (TypeError, ValueError) as error:
            raise ValueError(f"the model in {path} holds {name}={value!r}, which fails its check: {error}. The file "
                             f"was edited or corrupted: pass a valid value when loading, {cls.__name__}.load(path, "
                             f"{name}=...)") from error


def saved_version_note(cls: Any, path: Any, saved_by: Any, missing: list[str]) -> str | None:
    """The warning for a ``cls`` model saved by another sb3-hapi version or lacking hyperparameters, or ``None``."""
    version = saved_by.get("sb3_hapi") if isinstance(saved_by, dict) else None
    if version == __version__ and not missing:
        return None
    recorded = saved_by.get("hyperparameters") if isinstance(saved_by, dict) else None
    dropped = sorted(set(recorded or ()) - set(hyperparameter_names(cls)))
    origin = (f"was saved by sb3-hapi {version}" if version is not None else
              "records no sb3-hapi version (saved before versions were recorded)")
    defaults = validate(cls, {})
    hierarchy = defaults["hierarchy"]
    parts = [f"the model in {path} {origin}; this is sb3-hapi {__version__}"]
    if missing:
        listed = ", ".join(f"{name}={plain(getattr(hierarchy, name) if name in HIERARCHY_ARGUMENTS else defaults[name])!r}"
                           for name in missing)
        parts.append(f"it saved no value for {len(missing)} hyperparameter(s), which take today's defaults: {listed}. "
                     f"Pass the values it was trained with to {cls.__name__}.load(path, ...) to keep them, and save "
                     "it again to record them")
    else:
        parts.append("every hyperparameter it uses was saved and keeps its saved value")
    if dropped:
        parts.append(f"it records {', '.join(dropped)}, which this version no longer has (ignored)")
    return "; ".join(parts)
