"""The ego's constant-speed prediction for highway-env's junction priority rule, without copying the road.

At the intersection, highway-env's `RegulatedRoad` checks every pair of vehicles for a possible
conflict five times a second, predicting each vehicle 3 s ahead at constant speed. A plain
kinematic `Vehicle` (the ego a policy drives) predicts itself by deep-copying itself and
stepping the copy, and the copy's `road` reference takes the whole road along: every vehicle,
the network, every lane. On intersection-dense that copying was 38 % of an oracle roll-out.

`predict_without_road_copy` is highway-env's method (`kinematics.Vehicle.
predict_trajectory_constant_speed`) with the copy sharing the live road and its lanes: the
copy's steps only read the road (its closest lane, `record_history`), so the positions and
headings are highway-env's, bit for bit.
"""
from __future__ import annotations

import copy
import types

import numpy as np


def predict_without_road_copy(vehicle, times: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """(positions [2] per time, headings) of `vehicle` at `times` [s] under highway-env's
    constant-speed prediction (its `prediction_type`), the copy stepped on the live road."""
    if vehicle.prediction_type == "zero_steering":
        action = {"acceleration": 0.0, "steering": 0.0}
    elif vehicle.prediction_type == "constant_steering":
        action = {"acceleration": 0.0, "steering": vehicle.action["steering"]}
    else:
        raise ValueError(f"unknown prediction_type {vehicle.prediction_type!r}")
    dt = np.diff(np.concatenate(([0.0], times)))
    road = vehicle.road
    memo: dict[int, object] = {id(road): road}
    if road is not None:
        network = road.network
        memo[id(network)] = network
        for lane in network.lanes_list():
            memo[id(lane)] = lane
    v = copy.deepcopy(vehicle, memo)
    v.act(action)
    positions, headings = [], []
    for t in dt:
        v.step(t)
        positions.append(v.position.copy())
        headings.append(v.heading)
    return positions, headings


def install_constant_speed_prediction(vehicle) -> None:
    """Make this vehicle instance predict itself without copying the road (a deep copy of the
    vehicle, the oracle's fork of the scene, carries it along)."""
    vehicle.predict_trajectory_constant_speed = types.MethodType(predict_without_road_copy, vehicle)
