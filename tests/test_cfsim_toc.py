"""The simulated Crazyflie's TOCs, as real cflib downloads them, are the firmware's
(hardware/cf_toc.tsv): every name, type, access and persistence flag."""

from __future__ import annotations

import pytest

from hardware.cf_telemetry import LIVE
from hardware.cf_toc import tocs
from hardware.crazyflie_sim import SimFleet
from hardware.link import init_drivers
from hardware.testing import wait_until

CTYPE = {"uint8": "uint8_t", "uint16": "uint16_t", "uint32": "uint32_t", "int8": "int8_t",
         "int16": "int16_t", "int32": "int32_t", "float": "float", "fp16": "FP16"}


@pytest.fixture(scope="module")
def cf(tmp_path_factory):
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    init_drivers()
    with SimFleet([(0.0, 0.0)], decks=("bcFlow2",)) as fleet:
        cache = str(tmp_path_factory.mktemp("toc-cache"))
        with SyncCrazyflie(fleet.uris[0], cf=Crazyflie(rw_cache=cache)) as scf:
            yield scf.cf, fleet.drones[0]


def test_cflib_sees_the_firmware_log_toc(cf):
    cf, _ = cf
    log_toc, _ = tocs()
    got = {(g, n): e.ctype for g, names in cf.log.toc.toc.items() for n, e in names.items()}
    want = {(e.group, e.name): CTYPE[e.ctype] for e in log_toc.entries}
    assert got == want
    assert len(got) > 400 and got[("stabilizer", "roll")] == "float"


def test_cflib_sees_the_firmware_param_toc_with_types_access_and_persistence(cf):
    cf, _ = cf
    _, param_toc = tocs()
    for e in param_toc.entries:
        el = cf.param.toc.get_element(e.group, e.name)
        assert el is not None, e.full
        assert el.ctype == CTYPE[e.ctype], e.full
        assert (el.get_readable_access() == "RO") == e.readonly, e.full
        assert el.is_persistent() == e.persistent, e.full
    assert len(param_toc) > 250


def test_param_values_read_as_their_types(cf):
    cf, sim = cf
    assert cf.param.get_value("deck.bcFlow2") == "1"  # declared present
    assert cf.param.get_value("deck.bcLighthouse4") == "0"
    assert float(cf.param.get_value("posCtlPid.xVelMax")) == 1.0
    assert cf.param.get_value("stabilizer.estimator") == "2"  # Kalman, as with positioning
    cf.param.set_value("posCtlPid.xVelMax", 0.5)  # a write that takes effect
    assert wait_until(lambda: sim.params.get("posCtlPid.xVelMax") == 0.5, 2)
    assert sim._vel_caps()[0] == pytest.approx(0.55)


def test_every_live_log_variable_is_in_the_toc():
    """A regenerated TSV that renamed a variable the sim has physics for would make it read
    0 silently."""
    names = tocs()[0].index
    assert [k for k in LIVE if k not in names] == []
