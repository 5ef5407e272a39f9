"""The strategy registry: `get_strategy(name)` returns the class; build it with the Settings."""

from __future__ import annotations

from states.strategies.seed import SeedStrategy
from states.strategies.tower import TowerClassicStrategy, TowerStrategy
from states.strategy import Strategy, UnknownStrategyError

REGISTRY: dict[str, type[Strategy]] = {
    SeedStrategy.name: SeedStrategy, TowerStrategy.name: TowerStrategy,
    TowerClassicStrategy.name: TowerClassicStrategy,
}


def register(cls: type[Strategy]) -> type[Strategy]:
    """Add a strategy class under its `name` (usable as a decorator)."""
    REGISTRY[cls.name] = cls
    return cls


def get_strategy(name: str) -> type[Strategy]:
    """The strategy class registered as `name`; UnknownStrategyError lists the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise UnknownStrategyError(name, REGISTRY) from None
