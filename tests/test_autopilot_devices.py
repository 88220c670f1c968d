"""Device ids of real logs, decoded by the firmwares' own tables."""

from __future__ import annotations

import pytest

from magalign.autopilots.devices import decode_device_id

# (value, firmware, bus type, bus, address, devtype, chip), each worked out by hand from the
# bit layout bus_type:3 | bus:5 | address:8 | devtype:8 and the firmware's table:
# 592905 = 0x090C09: devtype 0x09, address 0x0C, low byte 0x09 = bus 1 << 3 | type 1 (I2C);
# 658945 = 0x0A0E01: devtype 0x0A, address 0x0E, bus 0, I2C;
# 589858 = 0x090022: devtype 0x09, address 0x00, low byte 0x22 = bus 4 << 3 | type 2 (SPI);
# 396825 = 0x060E19: devtype 0x06, address 0x0E, low byte 0x19 = bus 3 << 3 | type 1;
# 396809 = 0x060E09: devtype 0x06, address 0x0E, bus 1, I2C.
REAL_IDS = (
    (592905, "ardupilot", "I2C", 1, 0x0C, 0x09, "AK09916"),  # DEVTYPE_AK09916 = 0x09
    (658945, "ardupilot", "I2C", 0, 0x0E, 0x0A, "IST8310"),  # DEVTYPE_IST8310 = 0x0A
    (589858, "px4", "SPI", 4, 0x00, 0x09, "AK09916"),  # DRV_MAG_DEVTYPE_AK09916 0x09
    (592905, "px4", "I2C", 1, 0x0C, 0x09, "AK09916"),
    (396825, "px4", "I2C", 3, 0x0E, 0x06, "IST8310"),  # DRV_MAG_DEVTYPE_IST8310 0x06
    (396809, "px4", "I2C", 1, 0x0E, 0x06, "IST8310"),
)


@pytest.mark.parametrize(
    ("value", "firmware", "bus_type", "bus", "address", "devtype", "chip"), REAL_IDS
)
def test_real_ids(
    value: int, firmware: str, bus_type: str, bus: int, address: int, devtype: int, chip: str
) -> None:
    decoded = decode_device_id(value, firmware)
    assert (decoded.bus_type, decoded.bus, decoded.address, decoded.devtype, decoded.chip) == (
        bus_type,
        bus,
        address,
        devtype,
        chip,
    )
    assert decoded.describe() == f"{chip} on {bus_type} bus {bus} at address 0x{address:02X}"


def test_the_tables_differ_between_firmwares() -> None:
    # devtype 0x06 is ArduPilot's LSM9DS1 but PX4's IST8310.
    value = (0x06 << 16) | (0x1E << 8) | (1 << 3) | 1
    assert decode_device_id(value, "ardupilot").chip == "LSM9DS1"
    assert decode_device_id(value, "px4").chip == "IST8310"
    # bus type 5 is MSP in ArduPilot, serial in PX4.
    assert decode_device_id(5, "ardupilot").bus_type == "MSP"
    assert decode_device_id(5, "px4").bus_type == "serial"


def test_uavcan_and_unknown() -> None:
    uavcan = decode_device_id((0 << 16) | (125 << 8) | (0 << 3) | 3, "ardupilot")
    assert uavcan.chip is None
    assert "node 125" in uavcan.describe()
    unknown = decode_device_id((0xEE << 16) | (0x10 << 8) | (2 << 3) | 1, "px4")
    assert unknown.chip is None
    assert unknown.describe() == "device type 0xEE on I2C bus 2 at address 0x10"
    assert decode_device_id(0, "px4").describe() == "no device (id 0)"
    assert decode_device_id(592905.0, "px4").chip == "AK09916"


def test_bad_values() -> None:
    for value in (-1, 2**32, 1.5, "abc"):
        with pytest.raises(ValueError, match="whole number"):
            decode_device_id(value, "px4")  # type: ignore[arg-type]
