"""Whether a closed loop oscillates: the one oscillation measure of the paper's runs, the trace review and the
HIL verdicts.

The measure (the paper's "fluctuations" after the manoeuvre): the front axle force Fyf is high-pass filtered
above :data:`HIGH_PASS_HZ` (4th-order Butterworth, run forward and backward so it adds no phase lag) over the
whole run, and its RMS is taken over the window from :data:`SETTLE_S` after the driver's request δ_sw has
returned to 0 for good to the end of the run. The vehicle's own response to a lane change lies below about
1 Hz, so a well-damped loop leaves almost nothing above 3 Hz there; the first half second is left out because
every loop rings briefly at the end of the manoeuvre itself (a lightly damped one for a few tenths of a
second), which is not the oscillation that "does not converge after δ_sw returns to 0". A sustained
oscillation (a limit cycle) leaves an RMS of the order of the force limit; the loop is judged to oscillate
when the RMS exceeds :data:`OSCILLATION_FRACTION` of u_max. The dominant frequency in the window is reported
with it.

The series must be sampled uniformly (the 1 ms series of a run, or the 10 ms samples of a trace put on their
sampling instants); any rate whose Nyquist frequency lies well above the limit cycles (5–12 Hz) will do.
numpy and scipy are imported where they are used: the trace review imports this module at its start.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    import numpy as np

HIGH_PASS_HZ = 3.0
HIGH_PASS_ORDER = 4
SETTLE_S = 0.5  # left out after the steering ends (see the module docstring)
STEER_ZERO_RAD = 1e-9  # |δ_sw| below this counts as "returned to 0"
OSCILLATION_FRACTION = 0.05  # Fyf above 3 Hz after steering, RMS > 5 % of u_max: the loop oscillates
MIN_SAMPLES = 32  # fewer samples say nothing about a frequency


class Oscillation(NamedTuple):
    """High-frequency content of Fyf after the steering has ended."""

    rms_n: float | None  # None when the steering never returns to 0 before the end
    peak_hz: float | None
    window_s: tuple[float, float] | None


def post_steering_window(t: np.ndarray, steer: np.ndarray, settle_s: float = SETTLE_S) -> tuple[float, float] | None:
    """From ``settle_s`` after δ_sw's last non-zero value to the end; None if that leaves < 0.1 s."""
    import numpy as np

    active = np.nonzero(np.abs(steer) > STEER_ZERO_RAD)[0]
    first = int(active[-1]) + 1 if active.size else 0
    if first >= t.size:
        return None
    start, end = float(t[first]) + settle_s, float(t[-1])
    return (start, end) if end - start >= 0.1 else None


def fyf_oscillation(t: np.ndarray, fyf: np.ndarray, steer: np.ndarray) -> Oscillation:
    """RMS (N) and dominant frequency (Hz) of Fyf above HIGH_PASS_HZ in the post-steering window."""
    import numpy as np

    window = post_steering_window(t, steer)
    if window is None or t.size < MIN_SAMPLES:
        return Oscillation(None, None, None)
    from scipy.signal import butter, sosfiltfilt  # here: its import is most of a short review's time

    fs = 1.0 / float(np.median(np.diff(t)))
    sos = butter(HIGH_PASS_ORDER, HIGH_PASS_HZ, btype="highpass", fs=fs, output="sos")
    high = sosfiltfilt(sos, fyf)
    part = high[(t >= window[0]) & (t <= window[1])]
    rms = float(np.sqrt(np.mean(part * part)))
    spectrum = np.abs(np.fft.rfft(part * np.hanning(part.size)))
    freqs = np.fft.rfftfreq(part.size, 1.0 / fs)
    peak = float(freqs[int(np.argmax(spectrum))]) if part.size > 1 else None
    return Oscillation(rms, peak, window)


def oscillation_limit(u_max: float) -> float:
    """The RMS of Fyf above 3 Hz after steering beyond which the loop oscillates (N)."""
    return OSCILLATION_FRACTION * u_max


def oscillates(rms_n: float | None, u_max: float) -> bool:
    """Does a loop whose Fyf above 3 Hz after steering has this RMS oscillate (False when not measured)?"""
    return rms_n is not None and rms_n > oscillation_limit(u_max)
