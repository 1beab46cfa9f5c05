"""The model card: what a bundle is (name, version, pipeline, channels, rates, window, thresholds, provenance).

``card.json`` in a bundle directory; :mod:`.store` reads and writes it.
"""

from __future__ import annotations

import re

from ..validation import ValidationError

#: Model names: a letter or digit first, then letters, digits, ``.``, ``_``, ``-``; at most 64 characters.
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
REQUIRED_CARD_KEYS = ("name", "version", "pipeline", "ch_names", "sfreq", "n_times", "window_spec",
                      "preprocessing", "threshold", "files")


def missing_card_keys(card: dict) -> str:
    """``"expected keys ..., got a card without ..."`` for a card lacking required keys, else ``""``."""
    missing = [k for k in REQUIRED_CARD_KEYS if k not in card]
    return (f"expected keys {', '.join(REQUIRED_CARD_KEYS)}, got a card without {', '.join(missing)}"
            if missing else "")


def check_model_name(name) -> str:
    """Return `name` when it is a valid model name (:data:`NAME_PATTERN`), else raise ValidationError."""
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise ValidationError(
            f"model name: expected letters, digits, '.', '_' or '-' (starting with a letter or digit, at most 64), "
            f"got {name!r}"
        )
    return name



def input_ch_names(card: dict) -> list[str]:
    """The rows of a model's raw windows: the card's ``ch_names`` (EEG), then its ``aux_ch_names``."""
    return [*card["ch_names"], *(card.get("aux_ch_names") or [])]



def card_summary(card: dict, path=None) -> dict:
    """The short form of a card that listings show."""
    metrics = card.get("metrics", {})
    summary = {
        "name": card["name"],
        "version": int(card["version"]),
        "model": f"{card['name']}@{card['version']}",
        "pipeline": card["pipeline"]["name"],
        "created": card.get("created"),
        "n_channels": len(card["ch_names"]),
        "aux_ch_names": list(card.get("aux_ch_names") or []),
        "sfreq": card["sfreq"],
        "threshold": card["threshold"],
        "threshold_method": card.get("threshold_method"),
        "inner_cv_auc": metrics.get("inner_cv_auc_mean"),
        "subjects": card.get("subjects", []),
        "simulated": card.get("simulated"),
        "recentering": card.get("recentering", {}).get("method", "none"),
    }
    if path is not None:
        summary["path"] = str(path)
    return summary


