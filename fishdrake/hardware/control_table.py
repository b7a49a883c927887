"""The XM430-W350-T control table: the items fishdrake reads, writes or emulates.

Addresses, sizes, access, defaults and ranges from the e-Manual XM430-W350 page
(docs/hardware.md#control-table). EEPROM items (address < 64) are writable only while
Torque Enable is 0. Shared by the device layer (what the host writes) and the bus
emulator (what the servo accepts), so the two cannot disagree on an address.
"""

from dataclasses import dataclass

MODEL_NUMBER_XM430_W350 = 1020
EEPROM_END = 64  # addresses below this are EEPROM
TABLE_SIZE = 662  # through Indirect Data 56


@dataclass(frozen=True)
class Item:
    """One item of the XM430-W350-T control table: its address and size in bytes, whether it is
    writable, its factory default, the raw range accepted when writable, and whether it is
    signed. ``eeprom``: it sits in the EEPROM area (written only with torque off)."""
    name: str
    address: int
    size: int  # [bytes]
    writable: bool
    default: int = 0
    low: int | None = None  # accepted range when writable (raw units)
    high: int | None = None
    signed: bool = False

    @property
    def eeprom(self):
        return self.address < EEPROM_END


_ITEMS = (
    Item("model_number", 0, 2, False, MODEL_NUMBER_XM430_W350),
    Item("model_information", 2, 4, False, 0),
    Item("firmware_version", 6, 1, False, 48),
    Item("id", 7, 1, True, 1, 0, 252),
    Item("baud_rate", 8, 1, True, 1, 0, 7),
    Item("return_delay_time", 9, 1, True, 250, 0, 254),
    Item("drive_mode", 10, 1, True, 0, 0, 13),
    Item("operating_mode", 11, 1, True, 3, 0, 16),
    Item("secondary_id", 12, 1, True, 255, 0, 255),
    Item("protocol_type", 13, 1, True, 2, 1, 2),
    Item("homing_offset", 20, 4, True, 0, -1044479, 1044479, signed=True),
    Item("moving_threshold", 24, 4, True, 10, 0, 1023),
    Item("temperature_limit", 31, 1, True, 80, 0, 100),
    Item("max_voltage_limit", 32, 2, True, 160, 95, 160),
    Item("min_voltage_limit", 34, 2, True, 95, 95, 160),
    Item("pwm_limit", 36, 2, True, 885, 0, 885),
    Item("current_limit", 38, 2, True, 1193, 0, 1193),
    Item("velocity_limit", 44, 4, True, 200, 0, 1023),
    Item("max_position_limit", 48, 4, True, 4095, 0, 4095),
    Item("min_position_limit", 52, 4, True, 0, 0, 4095),
    Item("shutdown", 63, 1, True, 52, 0, 255),
    Item("torque_enable", 64, 1, True, 0, 0, 1),
    Item("led", 65, 1, True, 0, 0, 1),
    Item("status_return_level", 68, 1, True, 2, 0, 2),
    Item("registered_instruction", 69, 1, False, 0),
    Item("hardware_error_status", 70, 1, False, 0),
    Item("velocity_i_gain", 76, 2, True, 1920, 0, 16383),
    Item("velocity_p_gain", 78, 2, True, 100, 0, 16383),
    Item("position_d_gain", 80, 2, True, 0, 0, 16383),
    Item("position_i_gain", 82, 2, True, 0, 0, 16383),
    Item("position_p_gain", 84, 2, True, 800, 0, 16383),
    Item("feedforward_2nd_gain", 88, 2, True, 0, 0, 16383),
    Item("feedforward_1st_gain", 90, 2, True, 0, 0, 16383),
    Item("bus_watchdog", 98, 1, True, 0, 0, 127),
    Item("goal_pwm", 100, 2, True, 885, -885, 885, signed=True),
    Item("goal_current", 102, 2, True, 1193, -1193, 1193, signed=True),
    Item("goal_velocity", 104, 4, True, 0, -1023, 1023, signed=True),
    Item("profile_acceleration", 108, 4, True, 0, 0, 32767),
    Item("profile_velocity", 112, 4, True, 0, 0, 32767),
    Item("goal_position", 116, 4, True, 2048, -1048575, 1048575, signed=True),
    Item("realtime_tick", 120, 2, False, 0),
    Item("moving", 122, 1, False, 0),
    Item("moving_status", 123, 1, False, 0),
    Item("present_pwm", 124, 2, False, 0, signed=True),
    Item("present_current", 126, 2, False, 0, signed=True),
    Item("present_velocity", 128, 4, False, 0, signed=True),
    Item("present_position", 132, 4, False, 2048, signed=True),
    Item("velocity_trajectory", 136, 4, False, 0, signed=True),
    Item("position_trajectory", 140, 4, False, 0, signed=True),
    Item("present_input_voltage", 144, 2, False, 120),
    Item("present_temperature", 146, 1, False, 30),
)

ITEMS = {item.name: item for item in _ITEMS}
ITEM_AT = {item.address: item for item in _ITEMS}


def item_covering(address):
    """The item whose bytes include ``address``, or None for an undefined address."""
    for item in _ITEMS:
        if item.address <= address < item.address + item.size:
            return item
    return None


# Operating modes (address 11).
MODE_CURRENT = 0
MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_CURRENT_BASED_POSITION = 5
MODE_PWM = 16
OPERATING_MODES = (MODE_CURRENT, MODE_VELOCITY, MODE_POSITION, MODE_EXTENDED_POSITION,
                   MODE_CURRENT_BASED_POSITION, MODE_PWM)

# Hardware Error Status (70) / Shutdown (63) bits on the X series (docs/hardware.md#hardware-error-status).
HW_INPUT_VOLTAGE = 1 << 0
HW_OVERHEATING = 1 << 2
HW_MOTOR_ENCODER = 1 << 3
HW_ELECTRICAL_SHOCK = 1 << 4
HW_OVERLOAD = 1 << 5
HARDWARE_ERROR_BITS = {
    HW_INPUT_VOLTAGE: "Input Voltage Error",
    HW_OVERHEATING: "Overheating Error",
    HW_MOTOR_ENCODER: "Motor Encoder Error",
    HW_ELECTRICAL_SHOCK: "Electrical Shock Error",
    HW_OVERLOAD: "Overload Error",
}


def decode_hardware_error(status):
    """Labels of the bits set in a Hardware Error Status value (bits 1, 6, 7 are unused
    on the X series and reported as such)."""
    labels = [label for bit, label in HARDWARE_ERROR_BITS.items() if status & bit]
    unknown = status & ~sum(HARDWARE_ERROR_BITS)
    if unknown:
        labels.append(f"unused bits 0x{unknown:02X}")
    return labels


# Baud Rate register (8) codes, X430 family (docs/hardware.md#baud-rates).
BAUD_CODES = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5,
              4_000_000: 6, 4_500_000: 7}
# The XM430 rates that the Python SDK can also set (4.5 M is not in its list).
SUPPORTED_BAUDS = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)

# Start of the contiguous Present Current(126,2) · Velocity(128,4) · Position(132,4) block.
PRESENT_BLOCK_ADDRESS = 126
PRESENT_BLOCK_SIZE = 10
# The first servo's block reaches on to Present Input Voltage (144, 2 B, 0.1 V): the
# tail's one supply, read in the same bulk read as the present blocks (issue 30).
SUPPLY_BLOCK_SIZE = 144 + 2 - PRESENT_BLOCK_ADDRESS  # 20 B
INPUT_VOLTAGE_UNIT_V = 0.1

BUS_WATCHDOG_UNIT_S = 0.020  # 20 ms per unit (e-Manual description; the table row's µs is a typo)
RETURN_DELAY_UNIT_S = 2e-6
