"""Strategies are data: a named composition of a propagator and aiding sources, with their parameters.

A plugin registers one with ``registry.add_strategy("vd-l1", {...})`` (or a ``strategies.toml`` of package data,
:meth:`~navbench.registry.Registry.add_strategies`); a matrix file may define more inline under
``[strategies.<id>]``. The mapping form (the ids here are the first-party plugins')::

    description = 'USBL + magnetometer + embedded vehicle dynamics, level-1 perturbed model'
    propagator = { id = 'strapdown' }    # optional (default: the plugins' default INS); other keys: its factory's
    aiding = [ { id = 'usbl_tight' }, { id = 'magnetometer' }, { id = 'vehicle_dynamics', level = 1 } ]
    estimator = { id = 'ekf' }           # optional (default: the plugins' default estimator, the paper's EKF)

Aiding sources are applied in the listed order (sequential blocked updates), after one covariance prediction.

A strategy without ``estimator`` runs the registry's default one and is recorded without the key (its
:meth:`Strategy.to_dict`, and so the cell hashes of every strategy written before the estimator kind existed, are
unchanged); one that names it, even the default, is recorded with it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from navbench.config import check_factory_table
from navbench.errors import ComponentError, ConfigError


@dataclass(frozen=True)
class ComponentSpec:
    """A component id and the keyword parameters its factory receives."""

    id: str
    params: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, **dict(self.params)}


#: Estimator parameters the core passes itself (:class:`navbench.protocols.Estimator`): a strategy cannot set them.
ESTIMATOR_RESERVED = ("layout", "P0", "n_runs")


@dataclass(frozen=True)
class Strategy:
    id: str
    description: str
    propagator: ComponentSpec
    aiding: tuple[ComponentSpec, ...]
    #: The filter (kind ``estimator``); None: the registry's default (the paper's EKF), resolved when composed.
    estimator: ComponentSpec | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {
            "description": self.description,
            "propagator": self.propagator.to_dict(),
            "aiding": [spec.to_dict() for spec in self.aiding],
        }
        if self.estimator is not None:  # absent = the default: the form (and hash) of strategies before the kind
            out["estimator"] = self.estimator.to_dict()
        return out

    def estimator_spec(self, registry) -> ComponentSpec:
        """The estimator to build: the strategy's, or the registry's default (a ConfigError if there is none)."""
        if self.estimator is not None:
            return self.estimator
        try:
            return ComponentSpec(registry.default("estimator"))
        except ComponentError as exc:
            raise ConfigError(f"strategies.{self.id}.estimator: not set, and {exc}") from None

    @property
    def aiding_ids(self) -> tuple[str, ...]:
        return tuple(spec.id for spec in self.aiding)


def _component(path: str, value: Any) -> ComponentSpec:
    if isinstance(value, str):
        return ComponentSpec(value)
    if not isinstance(value, Mapping) or not isinstance(value.get("id"), str):
        raise ConfigError(f"{path} = {value!r}: expected a table with a string 'id' (and the component's parameters)")
    return ComponentSpec(value["id"], {k: v for k, v in value.items() if k != "id"})


def strategy_from_mapping(strategy_id: str, data: Mapping[str, Any], registry=None) -> Strategy:
    """Validate a strategy mapping (and, given a registry, that its components exist)."""
    path = f"strategies.{strategy_id}"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path} = {data!r}: expected a table")
    unknown = sorted(set(data) - {"description", "propagator", "aiding", "estimator"})
    if unknown:
        raise ConfigError(f"unknown key {path}.{unknown[0]}; allowed keys: aiding, description, estimator, "
                          "propagator")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{path}.description = {description!r}: expected a string")
    if "propagator" in data:
        propagator = _component(f"{path}.propagator", data["propagator"])
    else:  # the INS a plugin registered as the default (the core names none)
        try:
            propagator = ComponentSpec(registry.default("propagator") if registry is not None else "")
        except ComponentError as exc:
            raise ConfigError(f"{path}.propagator: not set, and {exc}") from None
    aiding_raw = data.get("aiding", [])
    if not isinstance(aiding_raw, list):
        raise ConfigError(f"{path}.aiding = {aiding_raw!r}: expected a list of aiding-source tables")
    aiding = tuple(_component(f"{path}.aiding[{i}]", item) for i, item in enumerate(aiding_raw))
    ids = [spec.id for spec in aiding]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{path}.aiding = {ids!r}: an aiding source may appear only once")
    estimator = _component(f"{path}.estimator", data["estimator"]) if "estimator" in data else None
    if estimator is not None:
        reserved = sorted(set(estimator.params) & set(ESTIMATOR_RESERVED))
        if reserved:
            raise ConfigError(f"{path}.estimator.{reserved[0]} = {estimator.params[reserved[0]]!r}: set by navbench "
                              f"itself ({', '.join(ESTIMATOR_RESERVED)} are not strategy parameters)")
    if registry is not None:
        # Parameter names and types against each factory's signature, now rather than deep inside a worker; the
        # components check their own ranges when they are built.
        factory = registry.get("propagator", propagator.id).obj
        check_factory_table(f"{path}.propagator", propagator.params, factory)
        for i, spec in enumerate(aiding):
            factory = registry.get("aiding", spec.id).obj
            check_factory_table(f"{path}.aiding[{i}]", spec.params, factory)
        if estimator is not None:
            check_factory_table(f"{path}.estimator", estimator.params, registry.get("estimator", estimator.id).obj,
                                ESTIMATOR_RESERVED)
    return Strategy(strategy_id, description, propagator, aiding, estimator)


def resolve_strategy(strategy_id: str, registry, inline: Mapping[str, Any] | None = None) -> Strategy:
    """A strategy by id: inline definitions (a matrix file's ``[strategies]``) first, then registered ones."""
    if inline and strategy_id in inline:
        return strategy_from_mapping(strategy_id, inline[strategy_id], registry)
    component = registry.get("strategy", strategy_id)
    return strategy_from_mapping(strategy_id, component.obj, registry)


__all__ = ["ESTIMATOR_RESERVED", "ComponentSpec", "Strategy", "resolve_strategy", "strategy_from_mapping"]
