"""The station contract, once: the port names and sizes every station exports.

The simulated station (:func:`palpate.diagrams.station.make_station`) and the hardware station
(:func:`palpate.diagrams.hardware_station.make_hardware_station`) both export exactly these
ports (the simulated one adds ``sim_`` outputs for reports and metrics), so a diagram built on
the names runs unchanged on either (docs/ARCHITECTURE.md, "The station contract").

Inputs:
- ``arm_position_command`` (4,): joint1..joint4 Goal Position [rad].
Outputs:
- ``arm_position_measured`` (4,): Present Position [rad], 4096 ticks per turn.
- ``imu_accel_S`` (3,): specific force in the MARG frame S [m/s^2].
- ``imu_gyro_S`` (3,): w_WS_S [rad/s].
- ``imu_mag_S`` (3,): magnetic field in S [uT].
- ``pressure_kPa`` (1,): barometer [kPa].

Pure Python (no Drake): :func:`check_station` reads any object with Drake's
``num_input_ports`` / ``get_input_port`` / ... interface.
"""

from __future__ import annotations

ARM_POSITION_COMMAND = "arm_position_command"
ARM_POSITION_MEASURED = "arm_position_measured"
IMU_ACCEL = "imu_accel_S"
IMU_GYRO = "imu_gyro_S"
IMU_MAG = "imu_mag_S"
PRESSURE = "pressure_kPa"

#: Input name -> size.
INPUT_SIZES = {ARM_POSITION_COMMAND: 4}
#: Output name -> size (the contract's outputs, in this order).
OUTPUT_SIZES = {ARM_POSITION_MEASURED: 4, IMU_ACCEL: 3, IMU_GYRO: 3, IMU_MAG: 3, PRESSURE: 1}

CONTRACT_INPUTS = tuple(INPUT_SIZES)
CONTRACT_OUTPUTS = tuple(OUTPUT_SIZES)
#: The MARG's three vector outputs, in S.
IMU_PORTS = (IMU_ACCEL, IMU_GYRO, IMU_MAG)
#: Every sensor output (the MARG's three and the barometer).
SENSOR_PORTS = IMU_PORTS + (PRESSURE,)
#: Prefix of the simulated station's extra, truth-only outputs.
SIM_PREFIX = "sim_"
#: Outputs a station may have (name -> size): ``imu_frame`` (2,), the sequence number and the
#: microcontroller's time stamp [s] of the newest valid sensor frame (the hardware station), by
#: which the probe controller judges the IMU's freshness (its values may be constant).
OPTIONAL_OUTPUTS = {"imu_frame": 2}


def station_mismatches(inputs: dict[str, int], outputs: dict[str, int], *,
                       allow_sim: bool) -> list[str]:
    """What keeps the ports ``inputs`` / ``outputs`` (name -> size) from being the contract:
    sentences naming the port, its size and the contract's (empty: they agree). ``allow_sim``:
    extra outputs named ``sim_*`` are allowed (the simulated station)."""
    problems = []
    for kind, have, want in (("input", inputs, INPUT_SIZES), ("output", outputs, OUTPUT_SIZES)):
        for name, size in want.items():
            if name not in have:
                problems.append(f"{kind} {name!r} ({size},) is missing")
            elif have[name] != size:
                problems.append(f"{kind} {name!r} has size {have[name]}, the contract {size}")
        for name in have:
            if kind == "output" and name in OPTIONAL_OUTPUTS:
                if have[name] != OPTIONAL_OUTPUTS[name]:
                    problems.append(f"output {name!r} has size {have[name]}, the contract "
                                    f"{OPTIONAL_OUTPUTS[name]}")
                continue
            if name not in want and not (allow_sim and kind == "output"
                                         and name.startswith(SIM_PREFIX)):
                problems.append(f"{kind} {name!r} is not in the contract")
    return problems


def station_ports(diagram) -> tuple[dict[str, int], dict[str, int]]:
    """(inputs, outputs) of a Drake System as name -> size (0 for abstract-valued ports)."""
    def sizes(count, get):
        out = {}
        for i in range(count):
            port = get(i)
            out[port.get_name()] = port.size() if _is_vector(port) else 0
        return out
    return (sizes(diagram.num_input_ports(), diagram.get_input_port),
            sizes(diagram.num_output_ports(), diagram.get_output_port))


def check_station(diagram, *, allow_sim: bool) -> None:
    """Raise ValueError naming every port of ``diagram`` that breaks the contract."""
    problems = station_mismatches(*station_ports(diagram), allow_sim=allow_sim)
    if problems:
        raise ValueError(f"{diagram.get_name() or 'the station'} breaks the station contract: "
                         + "; ".join(problems))


def _is_vector(port) -> bool:
    # PortDataType.kVectorValued without importing pydrake here.
    return port.get_data_type().name == "kVectorValued"


__all__ = ["ARM_POSITION_COMMAND", "ARM_POSITION_MEASURED", "CONTRACT_INPUTS",
           "CONTRACT_OUTPUTS", "IMU_ACCEL", "IMU_GYRO", "IMU_MAG", "IMU_PORTS", "INPUT_SIZES",
           "OPTIONAL_OUTPUTS", "OUTPUT_SIZES", "PRESSURE", "SENSOR_PORTS", "SIM_PREFIX",
           "check_station",
           "station_mismatches", "station_ports"]
