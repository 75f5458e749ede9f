"""A directory store of demonstrations and skill models, crash-safe.

Layout under ``root``::

    demos/<demo_id>.msgpack     one protocol.messages.Demonstration each
    models/<skill>.msgpack      one protocol.messages.SkillModel each
    tp_models/<skill>.msgpack   the skill's task-parameterised GMM (a SkillModel over the
                                stacked frame views, services/learner/tpgmm.py), when the
                                learner fits one (skill_kind = "tp")
    rejected/<demo_id>.msgpack  demonstrations refused at teach time (kept for inspection,
                                never learned from; services/learner/feasibility.py)

Every file is written whole to a temp file in the same directory (``.<name>.<random>.tmp``),
fsynced, renamed over the target with ``os.replace`` (atomic on POSIX) and the directory
fsynced, so a reader sees the old file or the new one, never half of one. A crash
leaves at most a stray temp file, which is never served. Opening the store scans every
directory and decodes every file; files that do not decode, or whose id does not match
their name, are reported as problems (returned and logged) and skipped.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from protocol.codec import DecodeError, decode, encode
from protocol.messages import Demonstration, Message, SkillModel
from services.runtime.files import TMP_SUFFIX, atomic_write, fsync_dir

log = logging.getLogger("lfd.learner.store")

# Ids become file names: letters, digits, '.', '_', '-', not starting with a dot (no
# hidden files, no '..'), at most 128 characters. Nothing can name a path elsewhere.
_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}")
SUFFIX = ".msgpack"

M = TypeVar("M", bound=Message)


class StoreError(Exception):
    """An id that is not valid, or an entry that is missing or cannot be read."""


@dataclass(frozen=True)
class Problem:
    """A file the store refused to serve, and why."""

    path: Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def validate_id(value: str, what: str = "id") -> str:
    """Return ``value`` if it is a safe file-name id, else raise StoreError."""
    if not isinstance(value, str) or not _ID.fullmatch(value) or ".." in value:
        raise StoreError(
            f"bad {what} {value!r}: use 1-128 letters, digits, '.', '_' or '-', "
            "not starting with '.' and without '..'"
        )
    return value


class _Shelf:
    """One directory of one message type, keyed by an id field."""

    def __init__(
        self, directory: Path, cls: type[M], id_field: str, what: str,
        check: Callable[[Message], None] | None = None,
    ) -> None:
        self.dir, self.cls, self.id_field, self.what = directory, cls, id_field, what
        self.check = check
        self.index: dict[str, Path] = {}

    def path(self, key: str) -> Path:
        return self.dir / f"{validate_id(key, self.what)}{SUFFIX}"

    def _read(self, path: Path) -> Message:
        """Decode one file; StoreError with the reason if it is not a valid entry."""
        try:
            data = path.read_bytes()
        except OSError as err:
            raise StoreError(f"cannot read: {err.strerror or err}") from None
        try:
            msg = decode(data, self.cls, key=str(path))
        except DecodeError as err:
            raise StoreError(f"corrupt or partial {self.cls.__name__}: {err.reason}") from None
        key = getattr(msg, self.id_field)
        if f"{key}{SUFFIX}" != path.name:
            raise StoreError(f"holds {self.what} {key!r}, which does not match the file name")
        if self.check is not None:
            try:
                self.check(msg)
            except ValueError as err:
                raise StoreError(f"unusable {self.cls.__name__}: {err}") from None
        return msg

    def scan(self, remove_temp: bool = False) -> list[Problem]:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.index.clear()
        problems = []
        for path in sorted(self.dir.iterdir()):
            name = path.name
            if name.endswith(TMP_SUFFIX):
                if remove_temp:
                    path.unlink(missing_ok=True)
                    problems.append(Problem(path, "unfinished write (temp file), removed"))
                else:
                    problems.append(Problem(path, "unfinished write (temp file), ignored"))
                continue
            if not name.endswith(SUFFIX) or not path.is_file():
                problems.append(Problem(path, "not a store file, ignored"))
                continue
            key = name[: -len(SUFFIX)]
            try:
                validate_id(key, self.what)
                self._read(path)
            except StoreError as err:
                problems.append(Problem(path, str(err)))
                continue
            self.index[key] = path
        return problems

    def save(self, msg: Message) -> Path:
        key = getattr(msg, self.id_field)
        path = self.path(key)
        atomic_write(path, encode(msg))
        self.index[key] = path
        return path

    def load(self, key: str) -> Message:
        path = self.path(key)
        if key not in self.index and not path.is_file():
            raise StoreError(f"no {self.what} {key!r} in {self.dir}")
        try:
            msg = self._read(path)
        except StoreError as err:
            # Damaged since the scan: stop serving it.
            self.index.pop(key, None)
            log.warning("%s: %s", path, err)
            raise StoreError(f"{path}: {err}") from None
        self.index[key] = path
        return msg

    def delete(self, key: str) -> bool:
        path = self.path(key)
        self.index.pop(key, None)
        try:
            path.unlink()
        except FileNotFoundError:
            return False
        fsync_dir(self.dir)
        return True


def _check_model(msg: Message) -> None:
    # A model that decodes can still be unusable (a covariance that is not positive
    # definite would make GMR fail or lie): such a file is not served either.
    from services.learner.gmm import GMMParams

    assert isinstance(msg, SkillModel)
    GMMParams.from_skill_model(msg)


def _check_tp_model(msg: Message) -> None:
    # As _check_model, and its variables must be the stacked frame views of a TP-GMM.
    from services.learner.gmm import GMMParams
    from services.learner.tpgmm import TPGMM

    assert isinstance(msg, SkillModel)
    TPGMM.from_params(GMMParams.from_skill_model(msg))


class DemoStore:
    """Demonstrations and skill models on disk; see the module docstring.

    ``remove_temp`` deletes the temp files of interrupted writes while scanning; only
    safe when no other process is writing into the same store at that moment.
    """

    def __init__(self, root: str | os.PathLike[str], *, remove_temp: bool = False) -> None:
        self.root = Path(root)
        self.remove_temp = remove_temp
        self._demos = _Shelf(self.root / "demos", Demonstration, "demo_id", "demo id")
        self._models = _Shelf(self.root / "models", SkillModel, "skill", "skill name",
                              check=_check_model)
        self._rejected = _Shelf(self.root / "rejected", Demonstration, "demo_id", "demo id")
        self._tp_models = _Shelf(self.root / "tp_models", SkillModel, "skill", "skill name",
                                 check=_check_tp_model)
        self.problems: list[Problem] = []
        self.rescan()

    def rescan(self) -> list[Problem]:
        """Scan every directory again; return (and log) the files that were skipped."""
        self.problems = (self._demos.scan(self.remove_temp)
                         + self._models.scan(self.remove_temp)
                         + self._rejected.scan(self.remove_temp)
                         + self._tp_models.scan(self.remove_temp))
        for p in self.problems:
            log.warning("store: skipped %s", p)
        return list(self.problems)

    # ------------------------------------------------------------------ demonstrations

    def save_demo(self, demo: Demonstration) -> Path:
        return self._demos.save(demo)

    def load_demo(self, demo_id: str) -> Demonstration:
        msg = self._demos.load(demo_id)
        assert isinstance(msg, Demonstration)
        return msg

    def list_demos(self, skill: str | None = None) -> list[str]:
        """Ids of the demos found valid (optionally only those of ``skill``), sorted."""
        ids = sorted(self._demos.index)
        if skill is None:
            return ids
        return [i for i in ids if self._skill_of(i) == skill]

    def _skill_of(self, demo_id: str) -> str | None:
        try:
            return self.load_demo(demo_id).skill
        except StoreError:
            return None

    def delete_demo(self, demo_id: str) -> bool:
        return self._demos.delete(demo_id)

    # ------------------------------------------------------------------ refused demonstrations

    def save_rejected(self, demo: Demonstration) -> Path:
        """Keep a refused demonstration apart from the learned ones (``rejected/``)."""
        return self._rejected.save(demo)

    def load_rejected(self, demo_id: str) -> Demonstration:
        msg = self._rejected.load(demo_id)
        assert isinstance(msg, Demonstration)
        return msg

    def list_rejected(self) -> list[str]:
        return sorted(self._rejected.index)

    # ------------------------------------------------------------------ models

    def save_model(self, model: SkillModel) -> Path:
        return self._models.save(model)

    def load_model(self, skill: str) -> SkillModel:
        msg = self._models.load(skill)
        assert isinstance(msg, SkillModel)
        return msg

    def list_models(self) -> list[str]:
        return sorted(self._models.index)

    def delete_model(self, skill: str) -> bool:
        return self._models.delete(skill)

    # ------------------------------------------------------------------ task-parameterised models

    def save_tp_model(self, model: SkillModel) -> Path:
        """Store a skill's TP-GMM beside its joint-space model (``tp_models/``)."""
        return self._tp_models.save(model)

    def load_tp_model(self, skill: str) -> SkillModel:
        msg = self._tp_models.load(skill)
        assert isinstance(msg, SkillModel)
        return msg

    def list_tp_models(self) -> list[str]:
        return sorted(self._tp_models.index)
