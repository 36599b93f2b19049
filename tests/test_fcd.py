"""Floating-car data: the project's writer gives SUMO's own FCD, and survives vehicles SUMO's writer crashes on."""

import subprocess
import sys
import textwrap
from pathlib import Path

import libsumo
from builders import straight_road
from test_idm import LENGTH, _plan

from cosim.core import IDMParams
from cosim.sumo.network import convert
from cosim.sumo.routes import RoutePlan, write_types_file
from cosim.sumo.session import SumoSession


def _fcd_body(path):
    """The timesteps of an FCD file, without SUMO's header comment and the slope attribute only SUMO writes."""
    text = path.read_text()
    return text[text.index("<fcd-export"):].replace(' slope="0.00"', "")


def test_fcd_equals_sumos_own_writer(tmp_path, monkeypatch):
    network = convert(straight_road(2, 800.0, speed=20.0))
    edge = network.edge_of(network.source_to_sumo["L0"][0])
    leader, follower = _plan("lead", edge, 0, 60.0, 8.0), _plan("follow", edge, 0, 30.0, 12.0)
    ego = _plan("ego", edge, 1, 40.0, 10.0, kind="ego")
    routes = RoutePlan(ego, {"lead": leader, "follow": follower}, ())
    types = tmp_path / "types.add.xml"
    write_types_file(types, routes, {"follow": IDMParams(v0=15.0, s0=2.0, T=1.2, a=1.5, b=2.0)})
    start = libsumo.start
    monkeypatch.setattr(libsumo, "start", lambda args: start([*args, "--fcd-output", str(tmp_path / "sumo.xml")]))
    with SumoSession(network, types, fcd_path=tmp_path / "ours.xml") as sim:
        sim.add(ego, False, 40.0 - LENGTH / 2, 3.2, 0.0)
        sim.add(leader, False, 60.0 - LENGTH / 2, 0.0, 0.0)
        sim.add(follower, True, 30.0 - LENGTH / 2, 0.0, 0.0)
        for k in range(60):
            sim.step()
            sim.place("lead", 60.0 - LENGTH / 2 + 8.0 * 0.1 * (k + 1), 0.0, 0.0, LENGTH, 8.0)
            sim.place("ego", 40.0 - LENGTH / 2 + 10.0 * 0.1 * (k + 1), 3.2, 0.0, LENGTH, 10.0)
    ours = _fcd_body(tmp_path / "ours.xml")
    assert ours.count("<timestep") == 60 and ours.count('id="follow"') == 60
    assert ours == _fcd_body(tmp_path / "sumo.xml")


def test_fcd_survives_a_vehicle_moved_past_a_dead_end(tmp_path):
    """SUMO 1.28's --fcd-output segfaults on a vehicle that moveToXY put beyond the network (a logged car just
    past the end of a lane that has no successor); the run must go on and write the vehicle without a lane."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from pathlib import Path
        from builders import straight_road
        from test_idm import LENGTH, _plan
        from cosim.sumo.network import convert
        from cosim.sumo.routes import RoutePlan, write_types_file
        from cosim.sumo.session import SumoSession
        network = convert(straight_road(1, 200.0))
        edge = network.edge_of(network.source_to_sumo["L0"][0])
        ego, car = _plan("ego", edge, 0, 20.0, 5.0, kind="ego"), _plan("car", edge, 0, 199.0, 5.0)
        tmp = Path({str(tmp_path)!r})
        write_types_file(tmp / "t.add.xml", RoutePlan(ego, {{"car": car}}, ()), {{}})
        with SumoSession(network, tmp / "t.add.xml", fcd_path=tmp / "fcd.xml") as sim:
            sim.add(ego, False, 20.0 - LENGTH / 2, 0.0, 0.0)
            sim.add(car, False, 200.6 - LENGTH / 2, 0.0, 0.0)
            sim.step()
            print("lane of car:", repr(sim.sumo.vehicle.getLaneID("car")))
            sim.step()
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "lane of car: ''" in proc.stdout  # the case SUMO's writer dies on did happen
    fcd = (tmp_path / "fcd.xml").read_text()
    car = [line for line in fcd.splitlines() if 'id="car"' in line]
    assert car and "lane=" not in car[0] and fcd.rstrip().endswith("</fcd-export>")
