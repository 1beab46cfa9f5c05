"""Pydantic models of the HTTP bodies, for validation of small bodies and for the OpenAPI document.

Score requests are *not* parsed through :class:`ScoreRequest`: a window of 60 × 200 floats would become 12,000
pydantic-validated objects. The score route decodes the samples with simdjson straight into NumPy and validates
shapes there (:mod:`api.decode`); :class:`ScoreRequest` only documents the body.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from bci_brake.bundle import card as bundle_card
from bci_brake.units import UNITS

Units = Literal[UNITS]  # type: ignore[valid-type]


class ErrorResponse(BaseModel):
    """Every error: a message naming the field and the expected value."""

    detail: str = Field(examples=["sfreq: expected 200 Hz, got 250 Hz"])
    field: str | None = Field(None, description="The request field at fault, when there is one.",
                              examples=["sfreq"])


class ScoreRequest(BaseModel):
    """JSON score request. Give ``windows`` (a batch) or ``window`` (one), not both."""

    model_config = ConfigDict(extra="forbid")

    windows: list[list[list[float]]] | None = Field(
        None, description="Raw EEG windows [n_windows][n_channels][n_times] in `units`, the last sample being "
        "the scored instant; n_times is the model card's (context_s + window_s) · sfreq.",
    )
    window: list[list[float]] | None = Field(None, description="One raw window [n_channels][n_times].")
    sfreq: float = Field(description="Sampling rate of the windows in Hz; must equal the model card's.",
                         examples=[200])
    ch_names: list[str] = Field(
        description="Channel of each row, in the order sent. Any order; extra channels are ignored; every "
        "channel of the model card must be present.", examples=[["Fp1", "Fpz", "Fp2", "..."]],
    )
    units: Units = Field("uV", description="Units of the samples (µV by default).")


class ScoreResponse(BaseModel):
    """Scores of the windows, in request order."""

    model: str = Field(description="The bundle that scored: name@version.", examples=["riemann@2"])
    p_brake: list[float] = Field(description="Probability of brake intention per window.", examples=[[0.91]])
    i_eeg: list[int] = Field(description="1 when p_brake >= threshold, else 0: each window's own decision (a "
                             "card's evidence accumulator applies over consecutive scores, in streams).",
                             examples=[[1]])
    threshold: float = Field(description="Decision threshold of the model card.", examples=[0.5])
    quality: list[Literal["ok", "artifact"]] = Field(
        description="Per window: 'artifact' when a preprocessed channel exceeds the peak-to-peak limit or a "
        "raw channel is flat. Windows are scored either way.", examples=[["ok"]],
    )


class HealthResponse(BaseModel):
    status: Literal["ok"] = "ok"


class RefusalModel(BaseModel):
    model: str = Field(description="name@version of the bundle directory.", examples=["riemann@3"])
    reason: str = Field(examples=["model.skops: sha256 mismatch, expected ab12…, got 9f3c…"])


class ReadyResponse(BaseModel):
    """Readiness: 200 with status ``ready`` when at least one model is served, else 503 ``not ready``."""

    status: Literal["ready", "not ready"]
    loaded: list[str] = Field(description="name@version of every served bundle.", examples=[["riemann@2"]])
    refused: list[RefusalModel] = Field(description="Bundles that failed to load, and why.")
    reason: str | None = Field(None, description="Why nothing is served, when nothing is.")


class ModelSummary(BaseModel):
    """Short card of one model (its default, highest loaded version)."""

    model_config = ConfigDict(extra="allow")

    name: str = Field(examples=["riemann"])
    version: int = Field(description="Version served when none is pinned.", examples=[2])
    model: str = Field(description="name@version.", examples=["riemann@2"])
    versions: list[int] = Field(description="Loaded versions, ascending.", examples=[[1, 2]])
    pipeline: str = Field(examples=["riemann-xdawn-ts"])
    created: str | None = Field(None, examples=["2025-01-01T00:00:00+00:00"])
    n_channels: int = Field(examples=[60])
    sfreq: float = Field(description="Rate of the raw windows the model takes, Hz.", examples=[200])
    n_times: int = Field(description="Samples per raw window.", examples=[200])
    window_s: float = Field(description="Classified part of a window, s.", examples=[0.6])
    context_s: float = Field(description="Filter context before it, s.", examples=[0.4])
    threshold: float = Field(examples=[0.5])
    threshold_method: str | None = Field(None, examples=["far"])
    inner_cv_auc: float | None = Field(None, description="Mean ROC AUC of the inner cross-validation.")
    subjects: list[str] = Field(description="Training subjects.", examples=[["01", "02"]])
    simulated: bool | None = Field(None, description="True when trained on simulated data.")
    recentering: str = Field(examples=["none"])


class ModelList(BaseModel):
    models: list[ModelSummary]


def _card_model() -> type[BaseModel]:
    """The full card's response model, one property per key of :class:`bci_brake.bundle.ModelCard` (its type
    and description), so the OpenAPI document and ``card.json`` share one definition."""
    card_fields = {}
    hints = typing.get_type_hints(bundle_card.ModelCard)
    for f in dataclasses.fields(bundle_card.ModelCard):
        if f.name in bundle_card.REQUIRED_KEYS or not f.init:  # window_s and context_s: derived, always written
            default = Field(description=f.metadata["doc"])
        elif f.default_factory is not dataclasses.MISSING:
            default = Field(default_factory=f.default_factory, description=f.metadata["doc"])
        else:
            default = Field(f.default, description=f.metadata["doc"])
        card_fields[f.name] = (hints[f.name], default)
    return create_model(
        "ModelCard", __config__=ConfigDict(extra="allow"),
        __doc__="The full model card (card.json) of a bundle: identity, inputs, preprocessing, decision rule, "
                "training data, metrics, library versions and the weights' sha256.",
        **card_fields)


ModelCard = _card_model()
