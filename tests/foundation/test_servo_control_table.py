"""Control table data checked against the e-manual's addresses (docs/servo_bus.md lists them)."""

import pytest

from foundation import control_table as ct

# (name, P1 address/size, P2 address/size), from the e-manual tables
EMANUAL = [
    ("model_number", (0, 2), (0, 2)),
    ("id", (3, 1), (7, 1)),
    ("baud_rate", (4, 1), (8, 1)),
    ("return_delay_time", (5, 1), (9, 1)),
    ("status_return_level", (16, 1), (68, 1)),
    ("torque_enable", (24, 1), (64, 1)),
    ("led", (25, 1), (65, 1)),
    ("goal_position", (30, 2), (116, 4)),
    ("present_position", (36, 2), (132, 4)),
    ("present_temperature", (43, 1), (146, 1)),
    ("moving", (46, 1), (122, 1)),
]


@pytest.mark.parametrize("model", ct.MODELS)
def test_common_items_sit_where_the_emanual_says(model):
    for name, p1, p2 in EMANUAL:
        for proto, spot in ((1, p1), (2, p2)):
            it = ct.table(model, proto)[name]
            assert (it.address, it.size) == spot, (model, proto, name)


@pytest.mark.parametrize("model", ct.MODELS)
def test_model_specific_items(model):
    p1, p2 = ct.table(model, 1), ct.table(model, 2)
    assert (p1["cw_angle_limit"].address, p1["ccw_angle_limit"].address) == (6, 8)
    assert (p1["present_load"].address, p1["present_voltage"].address) == (40, 42)
    assert (p2["max_position_limit"].address, p2["min_position_limit"].address) == (48, 52)
    assert (p2["operating_mode"].address, p2["hardware_error_status"].address) == (11, 70)
    assert (p2["present_velocity"].address, p2["present_input_voltage"].address) == (128, 144)
    load = "present_load" if model == "MX-28" else "present_current"
    assert p2[load].address == 126 and p2[load].signed
    assert ("current_limit" in p2) == (model != "MX-28")
    assert p2["present_position"].signed and not p1["present_position"].signed
    assert all(it.eeprom == (it.address < 64) for it in p2.items)
    assert all(it.eeprom == (it.address < 24) for it in p1.items)


def test_model_numbers():
    assert {(m, p): ct.table(m, p).model_number for m in ct.MODELS for p in (1, 2)} == {
        ("MX-28", 1): 29, ("MX-28", 2): 30, ("MX-64", 1): 310, ("MX-64", 2): 311,
        ("MX-106", 1): 320, ("MX-106", 2): 321}
    assert ct.model_by_number(2, 311) == "MX-64" and ct.model_by_number(1, 311) is None


def test_baud_registers():
    assert ct.register_from_baud(2, 1_000_000) == 3 and ct.register_from_baud(2, 3_000_000) == 5
    assert ct.register_from_baud(1, 1_000_000) == 1
    assert ct.register_from_baud(1, 57600) == 34          # the servo's 57142 is within 3 %
    assert ct.register_from_baud(1, 115200) == 16
    assert ct.bauds_compatible(57143, 57600) and not ct.bauds_compatible(57600, 115200)
    assert ct.register_from_baud(1, 3_000_000) == 252
    assert ct.baud_from_register(1, 34) == 57143 and ct.baud_from_register(2, 7) == 4_500_000
    with pytest.raises(ValueError):
        ct.register_from_baud(2, 1_500_000)
    with pytest.raises(ValueError):
        ct.baud_from_register(2, 8)
    with pytest.raises(ValueError):
        ct.table("MX-12", 2)
