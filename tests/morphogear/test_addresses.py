"""One address syntax across the commands: MAVSDK's URL form and the colon form, for mission run
--connection and calibrate --connect (handed to MAVSDK as its URL), and sim --master/--out (the
stub serves TCP); each refusal says what to type."""

from __future__ import annotations

import pytest

from companion.links import LinkError, mavsdk_url
from mav_sim_stub.fc.server import Endpoint, EndpointError


@pytest.mark.parametrize("typed, url", [
    ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpout:127.0.0.1:14550", "udpout://127.0.0.1:14550"),
    ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpout://127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin:0.0.0.0:5761", "tcpin://0.0.0.0:5761"),
    ("tcpin://0.0.0.0:5761", "tcpin://0.0.0.0:5761"),
    ("serial:/dev/ttyUSB0:57600", "serial:///dev/ttyUSB0:57600"),
    ("serial:///dev/ttyACM0:115200", "serial:///dev/ttyACM0:115200"),
])
def test_mavsdk_gets_its_url_whichever_form_was_typed(typed, url):
    assert mavsdk_url(typed) == url


@pytest.mark.parametrize("typed, says", [
    ("udp://:14540", "ambiguous"), ("udpin:0.0.0.0", "HOST:PORT"), ("tcpin://h:notaport", "not a number"),
    ("ftp://x:1", "unknown scheme"), ("udpin://0.0.0.0:14540 ", "whitespace")])
def test_a_bad_connection_is_refused_with_what_to_type(typed, says):
    with pytest.raises(LinkError, match=says):
        mavsdk_url(typed)


@pytest.mark.parametrize("typed, endpoint", [
    ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("tcpin://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("tcpin:0.0.0.0:5761", Endpoint("tcp", "0.0.0.0", 5761)),
    ("udpout://127.0.0.1:14550", Endpoint("udpout", "127.0.0.1", 14550)),
    ("udpin:0.0.0.0:0", Endpoint("udpin", "0.0.0.0", 0)),
])
def test_the_sims_endpoints_take_both_forms(typed, endpoint):
    assert Endpoint.parse(typed) == endpoint


@pytest.mark.parametrize("typed, says", [
    ("tcpout://127.0.0.1:5760", "serves TCP"), ("tcp://127.0.0.1:5760", "serves TCP"),
    ("serial:/dev/ttyUSB0:57600", "not a serial port"), ("/dev/ttyUSB0", "not a serial port"),
    ("udp:127.0.0.1:14550", "ambiguous")])
def test_the_sim_refuses_what_it_cannot_serve(typed, says):
    with pytest.raises(EndpointError, match=says):
        Endpoint.parse(typed)


@pytest.mark.parametrize("example", ["land_and_walk", "pick_and_place", "rotor_assisted_canter"])
def test_the_example_scripts_take_either_form_and_refuse_a_bad_one(example, monkeypatch, capsys):
    # each example hands MAVSDK the URL form whichever the user typed; its mission is not run
    import importlib

    mod = importlib.import_module(f"morphogear.examples.{example}")
    seen = []
    monkeypatch.setattr(mod.asyncio, "run", lambda coro: (seen.append(coro.cr_frame.f_locals), coro.close(), 0)[2])
    extra: list[str] = []
    for typed, url in (("udpin:127.0.0.1:14600", "udpin://127.0.0.1:14600"), ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760")):
        monkeypatch.setattr("sys.argv", [example, "--connection", typed, *extra])
        mod.main()
        args = seen[-1]
        got = args["args"].connection if "args" in args else args["connection"]
        assert got == url
    monkeypatch.setattr("sys.argv", [example, "--connection", "udp://:14540", *extra])
    with pytest.raises(SystemExit) as exc:
        mod.main()
    assert exc.value.code == 2 and "ambiguous" in capsys.readouterr().err
