"""navbench plugin ``imu``: the strapdown IMU sensor (paper eqs. 1–2, Table II)."""

from navbench import hookimpl
from navbench_imu.sensor import ImuNoise, ImuSensor, random_walk_psd, white_noise_psd

__all__ = ["ImuNoise", "ImuSensor", "random_walk_psd", "white_noise_psd"]


@hookimpl
def navbench_register(registry):
    """Register the ``imu`` sensor."""
    registry.add_sensor("imu", ImuSensor)
