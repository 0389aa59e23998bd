"""The web page's parts without a daemon: who may do what (access), the drop-oldest hand-over from
the loop (LiveHub), the live trace's decimation and peaks, the settings and `--web` option."""

from __future__ import annotations

import numpy as np
import pytest
from stemflex.config.network import is_loopback
from stemflex.config.processing import PeakSettings
from stemflex.config.settings import SettingsError, cli_overrides, load_settings
from stemflex.daemon.web.access import Access
from stemflex.daemon.web.live_hub import Event, LiveHub
from stemflex.daemon.web.live_trace import LiveTrace, verdict


class Cols:
    """The pipeline's SampleColumns, as the hub reads them."""

    def __init__(self, t_s: np.ndarray, value: np.ndarray) -> None:
        n = t_s.size
        self.t_s, self.value = t_s, value
        self.source = np.zeros(n, dtype=np.int64)
        self.device_t_s = np.full(n, np.nan)
        self.record = np.arange(n)


def test_loopback_without_token_needs_none_elsewhere_a_generated_one() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("127.3.4.5") and is_loopback("::1")
    assert is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.7") and not is_loopback("::")
    local = Access("127.0.0.1", None)
    assert not local.required and local.bearer_ok(None)
    anywhere = Access("0.0.0.0", None)
    assert anywhere.required and anywhere.generated and len(anywhere.token or "") >= 32
    assert not anywhere.bearer_ok(None) and not anywhere.bearer_ok("Bearer nope")
    assert anywhere.bearer_ok(f"Bearer {anywhere.token}") and anywhere.query_ok(anywhere.token)
    assert Access("0.0.0.0", None).token != anywhere.token  # a new one per start
    given = Access("127.0.0.1", "s3cret")  # a configured token is asked on loopback too
    assert given.required and not given.generated and given.bearer_ok("Bearer s3cret")
    assert not given.bearer_ok("Basic s3cret") and not given.query_ok("s3cre")


def test_rebinding_and_foreign_pages_are_refused_on_loopback() -> None:
    local = Access("127.0.0.1", None)
    for host in ("127.0.0.1:8470", "localhost:8470", "[::1]:8470", "127.0.0.1"):
        assert local.host_ok(host), host
    for host in ("evil.example:8470", "cart.lan:8470", None, ""):
        assert not local.host_ok(host), host  # a DNS-rebinding page has its own name here
    assert Access.origin_ok(None, "127.0.0.1:8470")  # not a browser
    assert Access.origin_ok("http://127.0.0.1:8470", "127.0.0.1:8470")
    assert not Access.origin_ok("http://evil.example", "127.0.0.1:8470")
    assert not Access.origin_ok("null", "127.0.0.1:8470")
    assert not Access.origin_ok("http://127.0.0.1:9999", "127.0.0.1:8470")


def test_hub_drops_the_oldest_and_counts_what_a_reader_lost() -> None:
    hub = LiveHub(capacity=4)
    slow, fast = hub.reader("slow"), hub.reader("fast")
    for i in range(3):
        hub.event("/plot", {"i": i}, i)
    assert [e.message["i"] for e in fast.take()] == [0, 1, 2]
    for i in range(3, 10):
        hub.event("/plot", {"i": i}, i)
    got = slow.take()
    assert [e.message["i"] for e in got] == [6, 7, 8, 9]  # the newest 4; 0..5 dropped
    assert slow.dropped == 6 and slow.taken == 4
    assert [e.message["i"] for e in fast.take()] == [6, 7, 8, 9] and fast.dropped == 3
    hub.event("/rejection", {"source": "socem", "reason": "bad"}, 11)
    assert hub.rejected == {"socem": 1}
    t = np.arange(5) * 0.001
    cols = Cols(t, np.arange(5.0))
    hub.samples("force_n", ["socem"], cols, np.arange(5) * 1000, 1, 4)
    (chunk,) = [c for c in fast.take() if not isinstance(c, Event)]
    assert chunk.value.tolist() == [1.0, 2.0, 3.0] and chunk.log_time_ns.tolist() == [1000, 2000, 3000]
    cols.value[:] = -1  # the pipeline reuses its arrays: the chunk holds a copy
    assert chunk.value.tolist() == [1.0, 2.0, 3.0]


def _feed_plot(
    resolution_mm: float, x_mm: np.ndarray, f_n: np.ndarray, chunk: int, peaks: bool = True
) -> tuple[LiveTrace, list]:
    """A plot started at t = 0, bar at x_mm (2 kHz), force f_n, handed over in chunks of ``chunk``."""
    hub = LiveHub(capacity=100_000)
    reader = hub.reader("web")
    trace = LiveTrace(resolution_mm, PeakSettings() if peaks else None, peaks_every_s=0.0)
    hub.samples("position_mm", ["socem"], Cols(np.array([-0.01]), np.array([x_mm[0]])), np.array([0]), 0, 1)
    start = {"event": "start", "plot_id": "P", "t_mono_ns": 0, "t_wall_ns": 0, "spacing_mm": 25.0}
    hub.event("/plot", start, 0)
    t = np.arange(x_mm.size) / 2000.0
    out = trace.feed(reader.take())
    for a in range(0, x_mm.size, chunk):
        b = min(a + chunk, x_mm.size)
        log_t = (t * 1e9).astype(np.int64)
        hub.samples("position_mm", ["socem"], Cols(t, x_mm), log_t, a, b)
        hub.samples("force_n", ["socem"], Cols(t, f_n), log_t, a, b)
        out += trace.feed(reader.take())
    return trace, out


def test_live_trace_keeps_each_buckets_min_and_max_and_is_bounded_by_travel() -> None:
    rng = np.random.default_rng(4)
    n = 20_000  # 10 s at 2 kHz, 300 mm
    x = np.linspace(0.0, 300.0, n)
    f = 10 * np.abs(np.sin(x / 25 * np.pi)) + rng.normal(0, 0.05, n)
    resolution = 0.5
    trace, _ = _feed_plot(resolution, x, f, chunk=37, peaks=False)
    trace._close_run()
    px, pf = np.array(trace.plot.travel), np.array(trace.plot.force)
    buckets = np.floor(x / resolution).astype(int)
    assert px.size <= 2 * (buckets.max() + 1)  # what a screen can show: <= 2 points per bucket
    assert px.size < n / 10
    for b in (0, 17, 300, int(buckets.max())):  # each bucket's extremes, computed here independently
        inside = buckets == b
        at = (np.floor(px / resolution) == b) | (np.isclose(px, x[inside].max()))
        assert np.isclose(pf[at].max(), round(f[inside].max(), 4), atol=1e-4)
        assert np.isclose(pf[at].min(), round(f[inside].min(), 4), atol=1e-4)
    assert np.all(np.diff(px) >= 0)


def test_live_trace_sends_growing_updates_and_finds_the_peaks_as_they_come() -> None:
    n = 12_000
    x = np.linspace(0.0, 240.0, n)
    phase = (x % 40.0) / 40.0
    f = np.where(phase < 0.8, 10 * phase / 0.8, 2.0)  # 6 stems: ramps to 10 N, slip to 2 N
    f[x > 239.0] = 0.0
    _, out = _feed_plot(0.25, x, f, chunk=400)
    updates = [d for name, d in out if name == "trace"]
    assert len(updates) >= n // 400 - 1
    starts = [u["from"] for u in updates]
    assert starts == sorted(starts) and starts[0] == 0
    peaks = [d for name, d in out if name == "peaks"]
    counts = [len(p["x"]) for p in peaks]
    assert counts == sorted(counts) and counts[-1] == 6  # found one by one as the slips come
    assert np.allclose(peaks[-1]["x"], np.arange(6) * 40 + 32, atol=0.5)


def test_verdict_colours() -> None:
    assert verdict({"ei_n_mm2": 1.0, "flags": []}) == "good"
    assert verdict({"ei_n_mm2": 1.0, "flags": ["noisy"]}) == "doubtful"
    assert verdict({"ei_n_mm2": None, "flags": ["too_few_peaks"]}) == "failed"


def test_web_settings_and_option() -> None:
    assert cli_overrides(web="8480") == {"web": {"enabled": True, "port": 8480}}
    assert cli_overrides(web="0.0.0.0:8480")["web"] == {"enabled": True, "host": "0.0.0.0", "port": 8480}
    assert cli_overrides(foxglove="[::1]:8765")["foxglove"] == {"enabled": True, "host": "::1", "port": 8765}
    with pytest.raises(SettingsError, match="--web 'eighty'"):
        cli_overrides(web="eighty")
    settings, _ = load_settings(None, cli_overrides(web="8480"), required=False)
    assert settings.web.host == "127.0.0.1" and settings.web.enabled and settings.control.token is None
    assert not settings.foxglove.enabled


def test_token_from_the_environment_is_never_written_out(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STEMFLEX_CONTROL__TOKEN", "do-not-log-me-please")
    settings, _ = load_settings(None, required=False)
    assert settings.control.token is not None
    assert settings.control.token.get_secret_value() == "do-not-log-me-please"
    assert "do-not-log-me-please" not in settings.to_json()  # the log and every MCAP file keep the settings
