"""Settings: the pydantic model (`Settings`) and its loading from defaults, TOML, env and CLI."""

from settings.loader import (
    CLI_OPTIONS,
    SettingsError,
    json_schema,
    load_settings,
    parse_value,
    to_json,
    to_toml,
)
from settings.model import Settings

__all__ = [
    "CLI_OPTIONS",
    "Settings",
    "SettingsError",
    "json_schema",
    "load_settings",
    "parse_value",
    "to_json",
    "to_toml",
]
