"""The station contract (palpate.diagrams.contract): its check names what breaks it."""

from palpate.diagrams.contract import (CONTRACT_INPUTS, CONTRACT_OUTPUTS, INPUT_SIZES,
                                       OUTPUT_SIZES, station_mismatches)


def test_the_contract_itself_passes():
    assert station_mismatches(dict(INPUT_SIZES), dict(OUTPUT_SIZES), allow_sim=False) == []
    assert CONTRACT_INPUTS == ("arm_position_command",)
    assert CONTRACT_OUTPUTS[0] == "arm_position_measured"


def test_a_wrong_size_a_missing_port_and_an_extra_port_are_named():
    outputs = dict(OUTPUT_SIZES)
    outputs["imu_gyro_S"] = 4
    del outputs["pressure_kPa"]
    outputs["sim_truth"] = 3
    problems = station_mismatches(dict(INPUT_SIZES), outputs, allow_sim=False)
    assert any("'imu_gyro_S' has size 4, the contract 3" in p for p in problems)
    assert any("'pressure_kPa' (1,) is missing" in p for p in problems)
    assert any("'sim_truth' is not in the contract" in p for p in problems)
    # The simulated station may add sim_ outputs, never an unprefixed one.
    problems = station_mismatches(dict(INPUT_SIZES), {**OUTPUT_SIZES, "sim_truth": 3},
                                  allow_sim=True)
    assert problems == []
    problems = station_mismatches({**INPUT_SIZES, "extra": 1}, dict(OUTPUT_SIZES),
                                  allow_sim=True)
    assert problems == ["input 'extra' is not in the contract"]
