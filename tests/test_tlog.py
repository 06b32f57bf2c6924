"""tlog writing and the fast reader against pymavlink's own."""


from mavwire import Wire, heartbeat, telemetry

from sim.wire.mav import mavutil
from sim.wire.tlog import TlogWriter, read_tlog


def _log(tmp_path, paper, n=50):
    path = tmp_path / "x.tlog"
    w = TlogWriter(path)
    veh, br = Wire(1, 1), Wire(1, 191)
    t0 = 1.7e9
    for k in range(n):
        for m in telemetry(paper.initial_plant_state, 0.05 * k):
            w.write(veh.bytes(m), t0 + 0.05 * k)
        w.write(br.bytes(heartbeat()), t0 + 0.05 * k + 0.001)
    w.close()
    return path


def _key(m):
    return (m.get_type(), m.get_srcSystem(), m.get_srcComponent(),
            tuple(sorted(m.to_dict().items())), round(m._timestamp, 6))


def test_the_fast_reader_yields_what_mavutil_yields(tmp_path, paper):
    path = _log(tmp_path, paper)
    ref = mavutil.mavlink_connection(str(path))
    expected = []
    while (m := ref.recv_match()) is not None:
        expected.append(_key(m))
    got = [_key(m) for m in read_tlog(path)]
    assert got == expected and len(got) == 200


def test_damage_is_reported_and_reading_resynchronises(tmp_path, paper):
    path = _log(tmp_path, paper, n=20)
    data = path.read_bytes()
    cut = len(data) // 2
    path.write_bytes(data[:cut] + b"\x01\x02garbage\x03" * 5 + data[cut:-9])
    kinds = [m.get_type() for m in read_tlog(path)]
    assert kinds.count("BAD_DATA") >= 2  # the garbage, then the truncated tail
    assert kinds[-1] == "BAD_DATA"
    assert kinds.count("ATTITUDE") >= 18  # the packets around the damage survive


def test_the_writer_flushes_within_a_second_without_close(tmp_path, paper):
    path = tmp_path / "live.tlog"
    clock = [100.0]  # the writer's flush clock, advanced by hand: no sleep
    w = TlogWriter(path, flush_period_s=0.2, clock=lambda: clock[0])
    veh = Wire(1, 1)
    for m in telemetry(paper.initial_plant_state, 0.0):
        w.write(veh.bytes(m))
    assert list(read_tlog(path)) == []  # buffered: the period has not passed
    clock[0] += 0.25
    w.write(veh.bytes(heartbeat()))  # a write after the period flushes everything
    # read while the writer is still open, as after a crash
    assert [m.get_type() for m in read_tlog(path)] == [
        "ATTITUDE", "LOCAL_POSITION_NED", "DEBUG_VECT", "HEARTBEAT"]
    w.close()
