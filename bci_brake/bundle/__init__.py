"""Trained models: the bundle that scores, its card, and their directories on disk.

- :mod:`.model`: :class:`ModelBundle` (preprocessor + estimator + window spec + card), the one scoring door, and
  :class:`ScoreResult`;
- :mod:`.card`: :class:`ModelCard`, the typed model card (``card.json``), and model names;
- :mod:`.store`: save and load with the trust checks (sha256, skops trusted types, torch ``weights_only``) and
  the registry ``REGISTRY/<name>/<version>/``.
"""

from .card import NAME_PATTERN, ModelCard, check_model_name, input_ch_names
from .model import CONTINUOUS_CHUNK, ModelBundle, ScoreResult
from .store import (
    CARD,
    SKOPS_FILE,
    TORCH_FILE,
    TRUSTED_TYPES,
    build_card_preprocessor,
    list_models,
    load_model,
    load_registered,
    next_version,
    parse_ref,
    read_card,
    registry_identity,
    registry_versions,
    resolve,
    save_to_registry,
)

__all__ = [
    "CARD", "CONTINUOUS_CHUNK", "NAME_PATTERN", "SKOPS_FILE", "TORCH_FILE", "TRUSTED_TYPES", "ModelBundle",
    "ModelCard", "ScoreResult", "build_card_preprocessor", "check_model_name", "input_ch_names",
    "list_models", "load_model", "load_registered", "next_version", "parse_ref", "read_card", "registry_identity",
    "registry_versions", "resolve", "save_to_registry",
]
