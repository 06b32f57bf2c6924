"""MAVSDK (the native binding, ``pip install mavsdk`` ≥ 4) as the ground station of the plant.

The plant is pointed at MAVSDK (``--listen udpout:``, MAVSDK listening on ``udpin://``):
MAVSDK discovers it from the plant's own heartbeat, its info plugin gets the
AUTOPILOT_VERSION, its param plugin the parameter set. Each blocking MAVSDK call has
its own timeout; the plant is always stopped at the end.
"""

import socket

import pytest
from cli_helpers import ROOT
from procs import Proc

mavsdk = pytest.importorskip("mavsdk", reason="mavsdk not installed")
try:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.param import Param
except (ImportError, OSError) as exc:  # the old gRPC package, or no native library
    pytest.skip(f"no native MAVSDK binding: {exc}", allow_module_level=True)

pytestmark = pytest.mark.slow
PAPER = ROOT / "configs" / "paper.toml"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavsdk_discovers_the_plant_and_gets_its_version_and_parameters(tmp_path):
    port = _free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    plant = None
    try:
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0  # SUCCESS
        plant = Proc(["plant", PAPER, "--listen", f"udpout:127.0.0.1:{port}", "--time",
                      "realtime", "--duration", "60"], tmp_path / "plant.stderr")
        plant.ready()
        vehicle = sdk.first_autopilot(15.0)
        assert vehicle is not None, "MAVSDK never saw the plant's heartbeat"
        version = Info(vehicle).get_version()  # raises InfoError "information not received"
        assert (version.flight_sw_major, version.flight_sw_minor) == (0, 1)
        params = Param(vehicle)
        assert params.get_param_float("MAV_GCS_SYSID") == 255.0
        assert params.get_param_float("MAV_SYSID") == 1.0
        everything = params.get_all_params()
        names = {p.name for p in everything.float_params}
        assert names == {"MAV_SYSID", "MAV_GCS_SYSID", "VG_HEARTBEAT_HZ", "VG_ATTITUDE_HZ",
                         "VG_LOCAL_POS_HZ", "VG_GLOBAL_POS_HZ", "VG_VEL_WATER_HZ"}
        assert not everything.int_params
    finally:
        if plant is not None:
            plant.signal()
            plant.wait(timeout=30)
            plant.close()
        sdk.destroy()
    assert "first message from 245/190" in plant.stderr  # MAVSDK's GCS ids
