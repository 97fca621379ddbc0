"""The master and the slave station joined by a real Zenoh link on loopback, in one script.

The API under `qpctrl master` / `qpctrl slave`: each station gets its own end of a Link over a
ZenohTransport (peer mode, scouting off, explicit endpoints: the slave listens on a free
127.0.0.1 port, the master connects), and each steps on its own; here one loop paced by
loop-rate-limiters steps both. Prints the phases, the measured round trip and the link counts.

    python examples/two_stations.py                      # the whole Sec. VI script, 53.5 s
    python examples/two_stations.py --steps 20 --no-viz
"""

from __future__ import annotations

import argparse
import socket
import time

import numpy as np
from loop_rate_limiters import RateLimiter

import qpctrl
from qpctrl.sim import MujocoSlave
from qpctrl.teleop.devices import ScriptedMaster
from qpctrl.teleop.link import Link, ZenohTransport
from qpctrl.teleop.master_station import MasterStation
from qpctrl.teleop.scenario import load_teleop_task
from qpctrl.teleop.slave_station import SlaveStation


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", default="daqp", help="QP back-end (default daqp)")
    parser.add_argument("--steps", type=int, default=None, help="ticks to run (default the whole task)")
    parser.add_argument("--no-viz", dest="viz", action="store_false", help="(no scene in this example)")
    args = parser.parse_args()

    task = load_teleop_task("singularity_avoidance")
    from dataclasses import replace

    cfg = replace(task.config, solver=args.solver, delay=0.0)  # the network's own delay
    robot = qpctrl.load_robot(task.model)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    clock = ZenohTransport.clock
    slave_link = Link(ZenohTransport("slave", listen=endpoint), cfg.resend_after, clock=clock)
    master_link = Link(ZenohTransport("master", connect=endpoint), cfg.resend_after, clock=clock)
    slave = SlaveStation(robot, MujocoSlave(task.initial_q, timestep=cfg.physics_dt), cfg, slave_link)
    master = MasterStation(robot, ScriptedMaster(list(task.master)), cfg, task.initial_q, master_link,
                           background=True)
    time.sleep(0.5)  # let the two peers connect
    n = args.steps or int(round((cfg.grasp_duration + task.duration) / cfg.dt))
    rate = RateLimiter(frequency=1.0 / cfg.dt, warn=False)
    try:
        for k in range(n):
            t = k * cfg.dt
            master.step(t)
            slave.step(t)
            rate.sleep()
        master.finish(n * cfg.dt)
    finally:
        master.close()
        slave_link.close()
        master_link.close()
    for tr in master.transitions:
        print(f"t = {tr.t:6.2f} s  {tr.old.name} -> {tr.new.name}: {tr.reason}")
    rtt = np.array(master.rtt) * 1e3
    if rtt.size:
        print(f"round trip: median {np.median(rtt):.2f} ms, p99 {np.percentile(rtt, 99):.2f} ms "
              f"over {rtt.size} reports")
    print(f"master end: {master_link.stats}")
    print(f"slave end:  {slave_link.stats}")
    print(f"slave SAFE_HOLD: {slave.hold.name}; final w = {robot.manipulability(slave.log[-1].q_slave)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
