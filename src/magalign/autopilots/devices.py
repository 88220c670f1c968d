"""The device ids both firmwares give their magnetometers, decoded into words.

Both firmwares pack a device id into 24 bits of a 32-bit integer, least significant first:
``bus_type`` (3 bits), ``bus`` (5 bits), ``address`` (8 bits), ``devtype`` (8 bits). ArduPilot:
``libraries/AP_HAL/Device.h`` (``union DeviceStructure``, ``enum BusType``); PX4:
``src/lib/drivers/device/Device.hpp`` (``struct DeviceStructure``, ``enum DeviceBusType``).
The bus types differ from 5 on (ArduPilot 5 MSP, 6 serial, 7 wide SPI; PX4 5 serial,
6 MAVLink), and so do the chip numbers in ``devtype``: ArduPilot's
``AP_Compass_Backend::DevTypes`` (``libraries/AP_Compass/AP_Compass_Backend.h``), PX4's
``DRV_MAG_DEVTYPE_*`` (``src/drivers/drv_sensor.h``). For a DroneCAN/UAVCAN sensor the
``address`` is the node id and ``devtype`` the sensor's index on that node, not a chip.

The firmwares store these ids as ``COMPASS_DEV_IDn`` (ArduPilot) and ``CAL_MAGn_ID`` (PX4) and
log them (ArduPilot ``PARM``; PX4 ``sensor_mag.device_id``).
"""

from __future__ import annotations

from dataclasses import dataclass

from magalign.autopilots.rotations import _firmware_name

__all__ = ["DeviceId", "decode_device_id"]

# enum BusType (ArduPilot AP_HAL/Device.h) and enum DeviceBusType (PX4 Device.hpp).
_BUS_TYPES = {
    "ardupilot": {0: "unknown", 1: "I2C", 2: "SPI", 3: "UAVCAN", 4: "SITL", 5: "MSP",
                  6: "serial", 7: "WSPI"},
    "px4": {0: "unknown", 1: "I2C", 2: "SPI", 3: "UAVCAN", 4: "SITL", 5: "serial",
            6: "MAVLink"},
}  # fmt: skip

# ArduPilot AP_Compass_Backend::DevTypes (libraries/AP_Compass/AP_Compass_Backend.h).
_ARDUPILOT_CHIPS = {
    0x01: "HMC5883 (old driver)", 0x02: "LSM303D", 0x04: "AK8963", 0x05: "BMM150",
    0x06: "LSM9DS1", 0x07: "HMC5883", 0x08: "LIS3MDL", 0x09: "AK09916", 0x0A: "IST8310",
    0x0B: "ICM20948", 0x0C: "MMC3416", 0x0D: "QMC5883L", 0x0E: "MAG3110", 0x0F: "SITL",
    0x10: "IST8308", 0x11: "RM3100", 0x12: "RM3100 (unused id)", 0x13: "MMC5983",
    0x14: "AK09918", 0x15: "AK09915", 0x16: "QMC5883P", 0x17: "BMM350", 0x18: "IIS2MDC",
}  # fmt: skip

# PX4 DRV_MAG_DEVTYPE_* (src/drivers/drv_sensor.h).
_PX4_CHIPS = {
    0x01: "HMC5883", 0x02: "LSM303D", 0x03: "simulated (MAGSIM)", 0x04: "AK8963",
    0x05: "LIS3MDL", 0x06: "IST8310", 0x07: "RM3100", 0x08: "QMC5883L", 0x09: "AK09916",
    0x0B: "IST8308", 0x0C: "LIS2MDL", 0x43: "BMM150", 0x45: "LSM9DS1", 0x62: "LSM303AGR",
    0x88: "UAVCAN magnetometer",
}  # fmt: skip

_CHIPS = {"ardupilot": _ARDUPILOT_CHIPS, "px4": _PX4_CHIPS}

# The bus types whose address field is a node id, and whose devtype is no chip.
_NETWORKS = ("UAVCAN",)


@dataclass(frozen=True)
class DeviceId:
    """A magnetometer's device id, decoded.

    Attributes
    ----------
    value : int
        The id as the firmware stores it.
    bus_type : str
        ``"I2C"``, ``"SPI"``, ``"UAVCAN"``, ``"SITL"``, ``"MSP"``, ``"serial"``, ``"WSPI"``,
        ``"MAVLink"`` or ``"unknown"``.
    bus : int
        Which bus of that type, as the firmware numbers them.
    address : int
        The address on the bus (I2C address; SPI chip select; UAVCAN node id).
    devtype : int
        The firmware's device type number.
    chip : str or None
        The chip the firmware's table names for ``devtype``, or None (not in the table, or a
        UAVCAN sensor, whose ``devtype`` is its index on the node).
    """

    value: int
    bus_type: str
    bus: int
    address: int
    devtype: int
    chip: str | None

    def describe(self) -> str:
        """The id in words, e.g. ``"AK09916 on I2C bus 1 at address 0x0C"``."""
        if self.value == 0:
            return "no device (id 0)"
        if self.bus_type in _NETWORKS:
            return f"{self.bus_type} sensor {self.devtype} of node {self.address} on bus {self.bus}"
        chip = self.chip or f"device type 0x{self.devtype:02X}"
        return f"{chip} on {self.bus_type} bus {self.bus} at address 0x{self.address:02X}"


def decode_device_id(value: int, firmware: str) -> DeviceId:
    """Decode a device id as ``firmware`` packs it.

    Parameters
    ----------
    value : int
        ``COMPASS_DEV_IDn`` (ArduPilot), ``CAL_MAGn_ID`` or ``sensor_mag.device_id`` (PX4); a
        float holding an integer is accepted (parameters travel as floats).
    firmware : str
        ``"ardupilot"`` or ``"px4"``.

    Returns
    -------
    DeviceId

    Raises
    ------
    ValueError
        For a value that is not a whole number in 0 .. 2**32 - 1.
    """
    name = _firmware_name(firmware)
    try:
        number = int(value)
        whole = float(number) == float(value)
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole or not 0 <= number < 2**32:
        raise ValueError(f"A device id is a whole number from 0 to 4294967295; got {value!r}.")
    bus_type_code = number & 0x07
    bus = (number >> 3) & 0x1F
    address = (number >> 8) & 0xFF
    devtype = (number >> 16) & 0xFF
    bus_type = _BUS_TYPES[name].get(bus_type_code, "unknown")
    chip = None if bus_type in _NETWORKS else _CHIPS[name].get(devtype)
    return DeviceId(number, bus_type, bus, address, devtype, chip)
