"""Gymnasium environments of interferometer_gym, registered on ``import interferometer_gym``."""

from .base import InterferometerEnv, InterferometerVectorEnv
from .fourarm import FourArmEnv, FourArmVectorEnv
from .mz import MZEnv, MZVectorEnv

__all__ = ["FourArmEnv", "FourArmVectorEnv", "InterferometerEnv", "InterferometerVectorEnv", "MZEnv", "MZVectorEnv"]
