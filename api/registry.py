"""The models a server holds: every ``registry/<name>/<version>/`` bundle loaded once at start-up.

A bundle that fails to load (tampered weights, incompatible card) or cannot score on its own (a re-centred
cross-subject model waiting for :meth:`~bci_brake.bundle.ModelBundle.set_reference`) is *refused*: logged with
its name and the reason, reported by ``/readyz``, and the other bundles are served. A request names a model as
``name`` (its highest loaded version) or ``name@version``; names and versions follow :mod:`bci_brake.bundle` (a
letter or digit first, then letters, digits, ``.``, ``_``, ``-``; integer versions), so no request can name a
path.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import orjson

from bci_brake.bundle import CARD, NAME_PATTERN, load_model, parse_ref, registry_versions
from bci_brake.validation import BciBrakeError, ModelError, shown

log = logging.getLogger("bci_brake.api")


class UnknownModel(BciBrakeError, LookupError):
    """The requested model or version is not served (HTTP 404)."""


@dataclass(frozen=True)
class Refusal:
    """A bundle directory that was not loaded, and why."""

    model: str
    reason: str


@dataclass(frozen=True)
class Served:
    """A served bundle with the name and version it is addressed by (its registry directories)."""

    name: str
    version: int
    bundle: object

    @property
    def ref(self) -> str:
        """``name@version``, as reported in score responses and metrics."""
        return f"{self.name}@{self.version}"


def _check_sendable(card, where) -> None:
    """Refuse a card that the model routes could not send: orjson writes no integer past 64 bits (JSON and
    Python have no bound), and one such value in a hand-edited card made ``GET /v1/models`` a 500 for every model."""
    try:
        orjson.dumps(card.to_dict(), option=orjson.OPT_SERIALIZE_NUMPY)
    except orjson.JSONEncodeError as exc:
        raise ModelError(f"{where}: expected values JSON can carry (integers within 64 bits), got {exc}") from None


@dataclass
class ModelRegistry:
    """Bundles loaded from a registry directory.

    Parameters
    ----------
    root : path-like or None
        ``<root>/<name>/<version>/`` bundle directories (``card.json`` plus weights). None or a missing, empty or
        unreadable directory gives an empty registry; the server then starts and reports not ready.

    Attributes
    ----------
    models : dict of str to dict of int to ModelBundle
        ``models[name][version]``, versions in ascending order.
    refused : list of Refusal
        Bundles that failed to load.
    reason : str or None
        Why nothing is served, when nothing is.
    """

    root: Path | None = None
    models: dict = field(default_factory=dict)
    refused: list[Refusal] = field(default_factory=list)
    reason: str | None = None

    @classmethod
    def load(cls, root) -> ModelRegistry:
        """Load every bundle under `root`; refusals are logged and kept, never raised."""
        reg = cls(root=None if root is None else Path(root))
        try:  # is_dir too: a folder above the registry that may not be searched raises PermissionError there
            if reg.root is None or not reg.root.is_dir():
                reg.reason = f"registry: expected a directory of <name>/<version>/ bundles, got {root!s} (missing)"
                log.warning("%s", reg.reason)
                return reg
            names = sorted(p.name for p in reg.root.iterdir() if p.is_dir() and NAME_PATTERN.match(p.name))
        except OSError as exc:  # an unreadable registry serves nothing, as a missing one: the server still starts
            reg.reason = (f"registry: expected a readable directory of <name>/<version>/ bundles, got {root!s} "
                          f"({exc.strerror or exc})")
            log.warning("%s", reg.reason)
            return reg
        for name in names:
            try:
                versions = registry_versions(reg.root, name)
            except OSError as exc:  # an unreadable model folder refuses that model only
                reg._refuse(name, exc)
                continue
            for version in versions:
                try:
                    bundle = load_model(reg.root / name / str(version), (name, version))
                    if bundle.needs_reference:
                        raise ModelError(
                            "recentering: expected a model that scores any subject, got a re-centred one that needs "
                            "the subject's reference windows (ModelBundle.set_reference) before scoring"
                        )
                    _check_sendable(bundle.card, reg.root / name / str(version) / CARD)
                except Exception as exc:  # whatever breaks one bundle refuses that bundle only
                    reg._refuse(f"{name}@{version}", exc)
                    continue
                reg.models.setdefault(name, {})[version] = bundle
        if not reg.models:
            got = f"{len(reg.refused)} refused" if reg.refused else "none"
            reg.reason = f"registry: expected at least one loadable bundle in {reg.root}, got {got}"
            log.warning("%s", reg.reason)
        return reg

    def _refuse(self, ref: str, exc: Exception) -> None:
        reason = str(exc) if isinstance(exc, BciBrakeError) else f"{type(exc).__name__}: {exc}"
        self.refused.append(Refusal(model=ref, reason=reason))
        log.warning("refused model %s: %s", ref, reason)

    @property
    def loaded(self) -> list[str]:
        """``name@version`` of every served bundle."""
        return [f"{n}@{v}" for n, versions in self.models.items() for v in versions]

    def get(self, ref: str) -> Served:
        """The bundle for ``name`` (highest loaded version) or ``name@version``.

        Raises
        ------
        bci_brake.validation.ValidationError
            When `ref` is not a valid name or version (HTTP 422).
        UnknownModel
            When no such model or version is served (HTTP 404).
        """
        name, version = parse_ref(ref)
        versions = self.models.get(name)
        if versions is None:
            served = ", ".join(self.models) or "none"
            raise UnknownModel(f"model: expected one of {served}, got {shown(name)}")
        if version is None:
            version = next(reversed(versions))
        elif version not in versions:
            served = ", ".join(map(str, versions))
            raise UnknownModel(f"version: expected one of {served} for {name}, got {version}")
        return Served(name, version, versions[version])

    def versions(self, name: str) -> list[int]:
        """Loaded versions of `name`, ascending."""
        return list(self.models.get(name, {}))
