"""Gateway configuration: frozen pydantic models loaded from one TOML file.

A bad file fails at start with a :class:`ConfigError` that names the file, the field path,
the bad value and the reason. :mod:`~gateway.config.models` holds the sections,
:mod:`~gateway.config.loading` reads files, :mod:`~gateway.config.errors` words the
problems and :mod:`~gateway.config.reference` renders the field reference.
"""

from gateway.config.errors import ConfigError, FieldCheckError
from gateway.config.loading import load_config, parse_config, read_toml
from gateway.config.models import (
    POWER_BALANCE_TOLERANCE_PCT,
    AdaptationConfig,
    CanConfig,
    GatewayConfig,
    LoggingConfig,
    MapPoint,
    MonitorConfig,
    MotorConfig,
    MqttConfig,
    SpeedTorqueMapConfig,
    SupervisionConfig,
)
from gateway.config.ysc_models import YscConfig, YscDesignConfig, YscVehicleConfig

__all__ = [
    "POWER_BALANCE_TOLERANCE_PCT",
    "AdaptationConfig",
    "CanConfig",
    "ConfigError",
    "FieldCheckError",
    "GatewayConfig",
    "LoggingConfig",
    "MapPoint",
    "MonitorConfig",
    "MotorConfig",
    "MqttConfig",
    "SpeedTorqueMapConfig",
    "SupervisionConfig",
    "YscConfig",
    "YscDesignConfig",
    "YscVehicleConfig",
    "load_config",
    "parse_config",
    "read_toml",
]
