"""Fixtures shared by the tests; the stand-ins they are made of are plain classes in fakes.py."""
import pytest

from dscvf_gcs.mission import load_plan
from dscvf_gcs.station.loop import GroundStation
from dscvf_gcs.station.setup import setup_from_plan
from fakes import LOITER_MISSION, TEST_PLANE_PROFILE, FakeLink


@pytest.fixture()
def station():
    """A GroundStation on missions/loiter.yaml with the stand-in link (fakes.FakeLink), prepared: (station, link,
    recorded events as (kind, fields))."""
    setup = setup_from_plan(load_plan(LOITER_MISSION))
    link = FakeLink(setup)
    events = []
    st = GroundStation(setup, link, lambda kind, **f: events.append((kind, f)), duration_s=None,
                       clock_rate_hint=1.0, watchdog_wall_s=0.5)
    st.prepare(wait_wall_s=0.1)
    yield st, link, events
    st.watchdog.stop()
    st._workers.shutdown(wait=True)


@pytest.fixture
def profile_dir(tmp_path):
    """A folder holding testplane.yaml (fakes.TEST_PLANE_PROFILE), for missions of `type: testplane`."""
    import yaml
    d = tmp_path / "aircraft"
    d.mkdir()
    (d / "testplane.yaml").write_text(yaml.safe_dump(TEST_PLANE_PROFILE))
    return d
