"""The channel index table equals the contract, one constant per channel."""

from hoist_msgs_py import channels
from hoist_msgs_py.contract import RIG_MEASUREMENT


def test_every_measurement_channel_has_exactly_one_int_constant():
    consts = {name: getattr(channels, name) for name in channels.__all__
              if name.startswith('Y_') and isinstance(getattr(channels, name), int)}
    assert sorted(consts.values()) == list(range(len(RIG_MEASUREMENT.channels)))
    assert all(type(v) is int for v in consts.values())
    assert channels.N_Y == len(RIG_MEASUREMENT.channels)
    for name, index in channels.MEASUREMENT_INDEX.items():
        assert RIG_MEASUREMENT.channel_names[index] == name


def test_the_constants_name_the_contract_channels():
    assert RIG_MEASUREMENT.channel_names[channels.Y_F2] == 'tension_2'
    assert RIG_MEASUREMENT.channel_names[channels.Y_PB2] == 'chamber_pressure_2b'
    assert RIG_MEASUREMENT.channel_names[channels.Y_VD1] == 'drum_rope_velocity_1'
    assert RIG_MEASUREMENT.channel_names[channels.Y_K] == 'sample_index'
    assert channels.Y_LOAD == (channels.Y_PL1, channels.Y_PL2)


def test_the_kernels_read_the_one_table():
    from hoist_observers import design_model
    from hoist_plant import rig, safety

    assert design_model.Y_F1 is channels.Y_F1 and rig.Y_SD1 == channels.Y_SD1
    assert rig.N_Y == channels.N_Y
    assert safety.Y_CHAMBER is channels.Y_CHAMBER


def test_the_applied_voltage_constants_name_the_contract_channels():
    from hoist_msgs_py.contract import RIG_APPLIED

    names = RIG_APPLIED.channel_names
    assert names[channels.A_U1] == 'valve_voltage_1' and names[channels.A_U2] == 'valve_voltage_2'
    assert names[channels.A_AGE] == 'command_age_samples'
    assert names[channels.A_LATENCY] == 'command_latency_s'
    assert names[channels.A_SAFE] == 'safe_state' and channels.N_A == len(names)
