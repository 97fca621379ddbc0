"""The slave's admission (qpctrl.teleop.admission): the owner rule as a table, the value checks,
the seals, and the key folder."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from qpctrl.errors import QpctrlError
from qpctrl.teleop import messages as m
from qpctrl.teleop.admission import (
    CommandLimits,
    Decision,
    Gatekeeper,
    Incoming,
    Session,
    admit,
    after,
    vet,
)

FREE = Session()
OWNED = Session(owner=7, key_id="K", last_seq=10)

A, B, R = Decision.ACCEPT, Decision.BIND, Decision.REFUSE

# (case, session, message, decision, reason)
TABLE = [
    ("first Hello binds", FREE, Incoming("Hello", 7, 0, "K"), B, "bound"),
    ("Hello without a seal", FREE, Incoming("Hello", 7, 0, ""), R, "unsealed"),
    ("Hello with a refused certificate", FREE, Incoming("Hello", 7, 0, "K", "not signed by this CA"), R,
     "credential refused"),
    ("second master's Hello", OWNED, Incoming("Hello", 8, 0, "K2"), R, "slave taken"),
    ("second master with the same key", OWNED, Incoming("Hello", 8, 50, "K"), R, "slave taken"),
    ("owner's repeated Hello", OWNED, Incoming("Hello", 7, 11, "K"), A, ""),
    ("owner's Hello replayed", OWNED, Incoming("Hello", 7, 3, "K"), R, "replayed"),
    ("command before any Hello", FREE, Incoming("StreamCommand", 7, 0, "K"), R, "no session"),
    ("owner's next command", OWNED, Incoming("StreamCommand", 7, 11, "K"), A, ""),
    ("owner's command after a gap", OWNED, Incoming("StreamCommand", 7, 500, "K"), A, ""),
    ("owner's command replayed", OWNED, Incoming("StreamCommand", 7, 10, "K"), R, "replayed"),
    ("older command replayed", OWNED, Incoming("StreamCommand", 7, 2, "K"), R, "replayed"),
    ("owner's session, no valid seal", OWNED, Incoming("StreamCommand", 7, 11, ""), R, "unsealed"),
    ("owner's session, another key", OWNED, Incoming("EndSession", 7, 11, "K2"), R, "unsealed"),
    ("another session's command", OWNED, Incoming("StreamCommand", 8, 11, "K2"), R, "not the owner"),
    ("another session's EndSession", OWNED, Incoming("EndSession", 8, 99, "K2"), R, "not the owner"),
    ("owner's EndSession", OWNED, Incoming("EndSession", 7, 11, "K"), A, ""),
    ("a third peer's Ack", OWNED, Incoming("Ack", 9, 0, ""), R, "not a master message"),
    ("the owner's seal on an Ack", OWNED, Incoming("Ack", 7, 11, "K"), R, "not a master message"),
    ("a SlaveState on the master's key", OWNED, Incoming("SlaveState", 7, 11, "K"), R,
     "not a master message"),
]


@pytest.mark.parametrize("case,session,msg,decision,reason", TABLE, ids=[t[0] for t in TABLE])
def test_admission_table(case, session, msg, decision, reason):
    assert admit(session, msg) == (decision, reason)


def test_after_applies_the_decision():
    bound = after(FREE, Incoming("Hello", 7, 4, "K"), B)
    assert bound == Session(owner=7, key_id="K", last_seq=4)
    assert after(bound, Incoming("StreamCommand", 7, 9, "K"), A).last_seq == 9
    assert after(bound, Incoming("StreamCommand", 8, 99, "X"), R) == bound


LIMITS = CommandLimits(squeeze=(0.0, 100.0), shear=37.5, moment=3.75, speed=1.0, spin=2.0,
                       rates=(2.0, 2.0), lower=(-1.0,) * 14, upper=(1.0,) * 14, velocity=(1.0,) * 14,
                       arm_dof=7, accepted_joints=((0, 1, 2, 4, 5, 6),) * 2)
Q = np.zeros(14)
NAN6 = (float("nan"),) * 6


@pytest.mark.parametrize("msg,refused", [
    (m.StreamCommand(kind=m.CommandKind.COOPERATIVE, twist=(0.0, 0.05, 0, 0, 0, 0)), ""),
    (m.StreamCommand(kind=m.CommandKind.COOPERATIVE, twist=(1e300, 0, 0, 0, 0, 0)), "object twist"),
    (m.StreamCommand(kind=m.CommandKind.COOPERATIVE, twist=(0, 0, 0, 0, 0, 2.5)), "object twist"),
    (m.StreamCommand(kind=m.CommandKind.RATES, rates=(0.15, -1.9)), ""),
    (m.StreamCommand(kind=m.CommandKind.RATES, rates=(0.0, 1e300)), "redundant-axis rate"),
    (m.StreamCommand(internal_force=NAN6), ""),
    (m.StreamCommand(internal_force=(60.0, 0, 0, 0, 0, 0)), ""),
    (m.StreamCommand(internal_force=(250.0, 0, 0, 0, 0, 0)), "internal-force setpoint"),
    (m.StreamCommand(internal_force=(1e300, 0, 0, 0, 0, 0)), "internal-force setpoint"),
    (m.StreamCommand(internal_force=(-5.0, 0, 0, 0, 0, 0)), "internal-force setpoint"),
    (m.StreamCommand(internal_force=(50.0, 0, 0, 0, 0, 20.0)), "internal-force setpoint"),
    (m.StreamCommand(kind=m.CommandKind.GRASP, scale=3.0), "grasp scale"),
    (m.PhaseChange(phase="HOLD", redundant_joints=(2, 3)), "redundant joint 3"),
    (m.PhaseChange(phase="HOLD", redundant_joints=(-1, 4)), ""),
    (m.ExecutePath(times=(0.0, 0.5), joints=((0.0, 0.0), (0.1, 0.1)), redundant_joints=(2, 2)), ""),
    # a refused joint refuses the whole path (it would otherwise be followed on the old joint)
    (m.ExecutePath(times=(0.0, 0.5), joints=((0.0, 0.0), (0.1, 0.1)), redundant_joints=(3, 2)),
     "path refused: redundant joint 3"),
    (m.ExecutePath(times=(0.0, 0.5), joints=((0.0, 0.0), (0.1, 1.5)), redundant_joints=(2, 2)),
     "path refused: arm 2's joint 2 leaves its limits"),
    (m.ExecutePath(times=(0.0, 0.5), joints=((0.5, 0.0), (0.5, 0.0)), redundant_joints=(2, 2)),
     "path refused: arm 1's path starts"),
    (m.ExecutePath(times=(0.0, 0.01), joints=((0.0, 0.0), (0.5, 0.0)), redundant_joints=(2, 2)),
     "path refused: arm 1's joint 2 would move faster"),
    (m.ExecutePath(times=(0.0, 1e6), joints=((0.0, 0.0), (0.1, 0.0)), redundant_joints=(2, 2)),
     "path refused: times"),
])
def test_vet(msg, refused):
    why = vet(LIMITS, msg, Q, (2, 2))
    if refused:
        assert why.startswith(refused), why
    else:
        assert why == ""


# ---- seals and keys (the real cryptography) ------------------------------------------------------

cryptography = pytest.importorskip("cryptography")


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    from qpctrl.teleop.security import make_keys

    d = tmp_path_factory.mktemp("keys")
    make_keys(d)
    return d


def sealed(sealer, challenge, msg):
    return sealer.seal(challenge, m.encode(msg))


def test_gatekeeper_binds_one_master_and_refuses_the_rest(keys):
    from qpctrl.teleop.security import Sealer, load_key_dir

    gate = Gatekeeper(keys / "ca.pem")
    owner, other = Sealer(load_key_dir(keys, "master")), Sealer(load_key_dir(keys, "master"))
    ch = gate.challenge
    hello = m.Hello(seq=0, credential=owner.credential, session=5)
    assert gate.check(sealed(owner, ch, hello))[0] is not None
    assert gate.owner == 5
    cmd = m.StreamCommand(seq=1, session=5, kind=m.CommandKind.COOPERATIVE)
    got = gate.check(sealed(owner, ch, cmd))[0]
    assert isinstance(got, m.StreamCommand) and (got.seq, got.session, got.kind) == (1, 5, cmd.kind)
    assert gate.check(sealed(owner, ch, cmd)) == (None, "replayed")
    # the same key, another challenge (a recording replayed to another slave)
    assert gate.check(sealed(owner, bytes(16), replace(cmd, seq=2))) == (None, "unsealed")
    assert gate.check(m.encode(replace(cmd, seq=3))) == (None, "unsealed")  # no seal at all
    assert gate.check(sealed(other, ch, m.Hello(seq=0, credential=other.credential, session=6))) == \
        (None, "slave taken")
    assert gate.check(sealed(other, ch, replace(cmd, seq=9, session=6))) == (None, "not the owner")
    assert gate.check(b"\x00" * 30)[1].startswith("malformed")
    assert dict(gate.refused) == {"replayed": 1, "unsealed": 2, "slave taken": 1, "not the owner": 1}
    gate.release()  # the owner fell silent: the other master may take over
    hello = m.Hello(seq=1, credential=other.credential, session=6)
    assert gate.check(sealed(other, ch, hello))[0] is not None
    assert gate.owner == 6 and gate.binds == 2


def test_a_certificate_of_another_ca_or_a_bare_key_is_refused_with_tls(keys, tmp_path):
    from qpctrl.teleop.security import Sealer, load_key_dir, make_keys

    make_keys(tmp_path / "other")
    gate = Gatekeeper(keys / "ca.pem")
    for s in (Sealer(load_key_dir(tmp_path / "other", "master")), Sealer(None),
              Sealer(load_key_dir(keys, "slave"))):  # the slave's own certificate is no master's
        hello = m.Hello(seq=0, credential=s.credential, session=5)
        assert gate.check(sealed(s, gate.challenge, hello)) == (None, "credential refused")
    assert gate.owner == 0


def test_key_folder_errors_name_the_fix(keys, tmp_path):
    from qpctrl.teleop.security import add_station, load_key_dir, make_keys

    with pytest.raises(QpctrlError, match="ca.pem is missing.*qpctrl keys new"):
        load_key_dir(tmp_path, "master")
    make_keys(tmp_path / "b")
    (tmp_path / "mixed").mkdir()
    for f in ("ca.pem", "master.key"):
        (tmp_path / "mixed" / f).write_bytes((keys / f).read_bytes())
    (tmp_path / "mixed" / "master.pem").write_bytes((tmp_path / "b" / "master.pem").read_bytes())
    with pytest.raises(QpctrlError, match="not signed by ca.pem"):
        load_key_dir(tmp_path / "mixed", "master")
    with pytest.raises(QpctrlError, match="these keys are in use"):
        make_keys(keys)
    add_station(keys, "master-2")
    assert load_key_dir(keys, "master-2").station == "master-2"
    assert oct((keys / "master-2.key").stat().st_mode & 0o777) == "0o600"
