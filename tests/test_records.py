"""Typed tick records: one column list, the arrays a log is written from, and type checks."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl.teleop.records import MasterTick, SlaveTick, TickRecords, columns, slave_columns_in_master_log


def slave_tick(t: float, n: int = 14) -> SlaveTick:
    z = np.zeros
    return SlaveTick(t=t, q_slave=np.full(n, t), qdot_slave=z(n), w_slave=z(2), h_r=z(6),
                     h_r_true=z(6), h_r_des=z(6), object_slave=np.eye(4), flange_slave=z((2, 4, 4)),
                     status_slave="OK", safe_hold="NONE", tick_time=1e-5, command_slave="HOLD",
                     master_age=0.0, qdot_cmd=z(n), h_a=z(6), position_axes=0, degraded_level="",
                     degraded_residual=0.0, degraded_joints="", safe_hold_cause="",
                     wrench_sensor=z((2, 6)))


def test_the_columns_are_the_record_fields_in_order():
    assert columns(SlaveTick)[:3] == ("t", "q_slave", "qdot_slave")
    assert "phase" in columns(MasterTick) and "phase" not in columns(SlaveTick)


def test_arrays_stack_each_column_over_the_ticks():
    log = TickRecords(SlaveTick)
    for k in range(3):
        log.append(slave_tick(0.01 * k))
    A = log.arrays()
    assert set(A) == set(columns(SlaveTick))
    assert A["q_slave"].shape == (3, 14) and A["flange_slave"].shape == (3, 2, 4, 4)
    assert A["t"].tolist() == [0.0, 0.01, 0.02]
    assert A["status_slave"].tolist() == ["OK"] * 3
    assert log[-1].t == 0.02 and len(log) == 3


def test_a_log_takes_only_its_own_record_type():
    with pytest.raises(TypeError, match="MasterTick log takes MasterTick rows, got SlaveTick"):
        TickRecords(MasterTick).append(slave_tick(0.0))


def test_an_unknown_column_names_the_columns():
    with pytest.raises(KeyError, match="no column 'q_ghost'.*q_slave"):
        TickRecords(SlaveTick).column("q_ghost")


def test_records_are_frozen():
    with pytest.raises(AttributeError):
        slave_tick(0.0).t = 1.0  # type: ignore[misc]


def test_the_one_process_log_takes_every_slave_column_but_time():
    shared = slave_columns_in_master_log()
    assert "t" not in shared and "q_slave" in shared and "command_slave" in shared
    # a slave column the master also logs (as reported) has the same name on both records
    assert {"q_slave", "h_r", "safe_hold", "status_slave"} <= set(columns(MasterTick)) & set(shared)


def test_a_column_name_as_an_index_says_how_to_read_it():
    log = TickRecords(SlaveTick)
    log.append(slave_tick(0.0))
    with pytest.raises(TypeError, match=r"log\[-1\]\.h_r.*log\.column\('h_r'\)"):
        log["h_r"]  # type: ignore[index]
