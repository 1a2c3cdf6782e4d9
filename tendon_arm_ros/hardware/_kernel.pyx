# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True, nonecheck=False
"""The driver's 1 kHz tick, compiled (Cython): the controller's step and the COMMAND frame.

Optional: built by ``pip install`` (scripts/setup.sh) and by colcon when Cython and a C
compiler are there; without it the pure-Python code runs.  The pure-Python code is the
reference: :meth:`TensionController.step` and :func:`protocol.encode_message` are what
this module must equal (test_controller.py and test_protocol.py check it, step by step
and byte for byte).  Every arithmetic operation is the reference's, in the reference's
order (compiled with ``-ffp-contract=off``, so no fused multiply-add changes a rounding);
the one difference is the 9x9 matrix-vector product, which numpy hands to BLAS (whose
summation order is its own): the results agree to rounding (a few ulp), not bit for bit.
No rule of the driver lives here; the limits the controller applies (the tension clip,
the slew, the rate, the following-error clamp and the duty limit) are the reference's.
"""

import numpy as np

from libc.math cimport fabs, rint, isfinite
from libc.string cimport memcpy

cdef int N = 9


cdef inline double _max(double a, double b) noexcept nogil:
    # np.maximum: NaN propagates
    return a if (a >= b or a != a) else b


cdef inline double _min(double a, double b) noexcept nogil:
    return a if (a <= b or a != a) else b


def controller_step(ctl, counts_in, tension_in, command_in, double dt, bint enabled,
                    tension_rate):
    """:meth:`TensionController.step` on ``ctl`` (its state and configuration), the same
    arithmetic; returns (duty, tension_setpoint, position_reference, saturated, over)."""
    cfg = ctl.config
    counts_arr = np.array(counts_in, dtype=np.float64)  # a copy: kept as the last counts
    tension_arr = np.ascontiguousarray(tension_in, dtype=np.float64)
    cdef const double[::1] counts = counts_arr
    cdef const double[::1] tension = tension_arr
    dt = min(max(dt, 1e-4), 0.05)
    last_arr = ctl._last_counts if ctl._last_counts is not None else counts_arr
    cdef const double[::1] last = last_arr
    if dt != ctl._alpha_dt:
        ctl._alpha_dt = dt
        ctl._alpha = 1.0 - np.exp(-2 * np.pi * cfg.velocity_filter_hz * dt)
    cdef double alpha = ctl._alpha
    cdef const double[::1] v_old = ctl.velocity
    velocity_arr = np.empty(N)
    cdef double[::1] velocity = velocity_arr
    cdef int i, j
    for i in range(N):
        velocity[i] = v_old[i] + alpha * ((counts[i] - last[i]) / dt - v_old[i])
    ctl.velocity = velocity_arr
    ctl._last_counts = counts_arr
    cdef const double[::1] abort = cfg.abort_tension
    cdef const double[::1] t_min = cfg.tension_min
    cdef const double[::1] t_max = cfg.tension_max
    over_arr = np.empty(N, dtype=bool)
    cdef signed char[::1] over = over_arr.view(np.int8)
    for i in range(N):
        over[i] = tension[i] > abort[i]
    cdef double[::1] t_ref
    if not enabled or not ctl._active:
        # bumpless: the next enable starts from where the arm is
        ctl.x_ref = counts_arr
        t_ref_arr = np.empty(N)
        t_ref = t_ref_arr
        for i in range(N):
            t_ref[i] = _min(_max(tension[i], t_min[i]), t_max[i])
        ctl.t_ref = t_ref_arr
        ctl._active = enabled
        if not enabled:
            return (np.zeros(N), t_ref_arr, counts_arr, np.zeros(N, dtype=bool), over_arr)
    command_arr = np.ascontiguousarray(command_in, dtype=np.float64)
    cdef const double[::1] command = command_arr
    cdef const double[::1] t_ref_old = ctl.t_ref
    cdef double step_max = cfg.tension_rate_limit * dt
    cdef double tau = cfg.tension_time_constant
    cdef double target, gap_i
    cdef double gap[9]
    cdef double target_v[9]
    cdef double drive[9]
    t_ref_arr = np.empty(N)
    t_ref = t_ref_arr
    for i in range(N):
        target = _min(_max(command[i], t_min[i]), t_max[i])
        target_v[i] = target
        gap_i = target - t_ref_old[i]
        gap[i] = gap_i
        t_ref[i] = t_ref_old[i] + _min(_max(gap_i, -step_max), step_max)
        drive[i] = (t_ref[i] - tension[i]) / tau
    ctl.t_ref = t_ref_arr
    cdef double rate[9]
    cdef bint has_rate = False
    cdef double limit, r
    cdef const double[::1] rate_in
    if tension_rate is not None and np.count_nonzero(tension_rate):
        has_rate = True
        rate_arr = np.ascontiguousarray(tension_rate, dtype=np.float64)
        rate_in = rate_arr
        limit = cfg.tension_rate_limit
        for i in range(N):
            r = rate_in[i]
            if not isfinite(r):  # np.nan_to_num(nan=0, posinf=0, neginf=0)
                r = 0.0
            r = _min(_max(r, -limit), limit)
            # the planned rate where the setpoint follows it (not clipped, not slewing)
            if fabs(gap[i]) <= step_max and command[i] == target_v[i]:
                rate[i] = r
            else:
                rate[i] = r * 0.0
            drive[i] = drive[i] + rate[i]
    cdef const double[:, ::1] compliance = np.ascontiguousarray(ctl.compliance, dtype=np.float64)
    cdef const double[::1] mpc = cfg.metres_per_count
    cdef double pos_limit = cfg.position_rate_limit
    cdef const double[::1] max_err = ctl._max_err
    cdef const double[::1] x_old = ctl.x_ref
    cdef const double[::1] lf = ctl.load_following
    cdef const double[::1] kp = cfg.kp
    cdef const double[::1] kd = cfg.kd
    cdef double duty_limit = cfg.duty_limit
    cdef double acc, advance, x, lo, hi, d, own
    # a slack tendon to be tensioned is taken up at least at its own rate
    # (TensionController._slack_take_up)
    cdef double slack_n = ctl.SLACK_N
    x_arr = np.empty(N)
    cdef double[::1] x_ref = x_arr
    duty_arr = np.empty(N)
    cdef double[::1] duty = duty_arr
    sat_arr = np.empty(N, dtype=bool)
    cdef signed char[::1] saturated = sat_arr.view(np.int8)
    cdef double following[9]
    cdef bint any_learn = False
    cdef double learn_floor = ctl.LEARN_FLOOR_N
    for i in range(N):
        acc = 0.0
        for j in range(N):
            acc = acc + compliance[i, j] * drive[j]
        if tension[i] < slack_n:
            own = compliance[i, i] * drive[i]
            if own > 0 and own > acc:
                acc = own
        acc = _min(_max(acc, -pos_limit), pos_limit)
        advance = acc / mpc[i]
        if has_rate:
            advance = advance + lf[i] * rate[i]
        x = x_old[i] + advance * dt
        lo = counts[i] - max_err[i]
        hi = counts[i] + max_err[i]
        x = _min(_max(x, lo), hi)
        x_ref[i] = x
        following[i] = x - counts[i]
        d = kp[i] * following[i] - kd[i] * velocity[i]
        saturated[i] = fabs(d) >= duty_limit
        duty[i] = _min(_max(d, -duty_limit), duty_limit)
        if tension[i] > learn_floor:
            any_learn = True
    ctl.x_ref = x_arr
    if any_learn:
        _learn(ctl, tension, velocity, following, saturated, max_err, dt)
    return (duty_arr, t_ref_arr, x_arr, sat_arr, over_arr)


cdef void _learn(ctl, const double[::1] tension, const double[::1] velocity, double* following,
                 signed char[::1] saturated, const double[::1] max_err, double dt):
    """TensionController._learn_following on the channels that learn, as the reference."""
    cdef double floor = ctl.LEARN_FLOOR_N
    cdef double ridge = ctl.LEARN_VELOCITY_RIDGE
    cdef double w = min(dt / ctl.LEARN_TIME_CONSTANT_S, 1.0)
    cdef double bound_i
    cdef bint learn[9]
    cdef bint any_learn = False
    cdef int i, k
    for i in range(N):
        learn[i] = (tension[i] > floor and not saturated[i]
                    and fabs(following[i]) < 0.99 * max_err[i])
        any_learn = any_learn or learn[i]
    if not any_learn:
        return
    cdef double[:, ::1] m = ctl._moments  # updated in place, as np.copyto does
    cdef double t, v, e, tt, tv, vv, te, ve, det
    cdef double s[5]
    cdef double beta[9]
    cdef double gamma[9]
    cdef bint ok[9]
    cdef bint any_ok = False
    cdef double floor2 = floor ** 2
    for i in range(N):
        t, v, e = tension[i], velocity[i], following[i]
        if learn[i]:
            s[0] = t * t
            s[1] = t * v
            s[2] = v * v
            s[3] = t * e
            s[4] = v * e
            for k in range(5):
                m[k, i] = m[k, i] + w * (s[k] - m[k, i])
        tt, tv, vv, te, ve = m[0, i], m[1, i], m[2, i], m[3, i], m[4, i]
        vv = vv + ridge
        det = tt * vv - tv * tv
        ok[i] = learn[i] and tt > floor2 and det > 0
        any_ok = any_ok or ok[i]
        if ok[i]:
            beta[i] = (vv * te - tv * ve) / det
            gamma[i] = (tt * ve - tv * te) / det
    if not any_ok:
        return
    cdef const double[::1] bound = ctl._learn_bound
    cdef const double[::1] lf_old = ctl.load_following
    cdef const double[::1] vf_old = ctl.velocity_following
    lf_arr = np.empty(N)
    vf_arr = np.empty(N)
    cdef double[::1] lf = lf_arr
    cdef double[::1] vf = vf_arr
    for i in range(N):
        if ok[i]:
            lf[i] = _min(_max(beta[i], 0.0), bound[i])
            vf[i] = gamma[i]
        else:
            lf[i] = lf_old[i]
            vf[i] = vf_old[i]
    ctl.load_following = lf_arr
    ctl.velocity_following = vf_arr


# ---------------------------------------------------------------------- COMMAND frame
cdef unsigned short _crc16(const unsigned char* data, int n) noexcept nogil:
    """CRC-16/CCITT-FALSE (binascii.crc_hqx with init 0xFFFF)."""
    cdef unsigned int crc = 0xFFFF
    cdef int i, b
    for i in range(n):
        crc ^= (<unsigned int>data[i]) << 8
        for b in range(8):
            if crc & 0x8000:
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF
            else:
                crc = (crc << 1) & 0xFFFF
    return <unsigned short>crc


def encode_command(int seq, bint enable, unsigned int ack_sample, duty_in, int full_scale):
    """The wire bytes of a COMMAND frame: what ``encode_message(Command(enable,
    ack_sample, duty), seq)`` gives (protocol.py; COBS, CRC-16, delimiter)."""
    cdef const double[::1] duty = np.ascontiguousarray(duty_in, dtype=np.float64)
    if duty.shape[0] != N:
        raise ValueError(f"expected {N} duties, got {duty.shape[0]}")
    # body: type, seq, length (u16), payload <BBI9h>, crc (u16); little-endian
    cdef unsigned char body[4 + 24 + 2]
    cdef int payload_len = 24
    cdef int i, q
    cdef double d
    body[0] = 0x02
    body[1] = seq & 0xFF
    body[2] = payload_len & 0xFF
    body[3] = payload_len >> 8
    body[4] = 1 if enable else 0
    body[5] = 0
    body[6] = ack_sample & 0xFF
    body[7] = (ack_sample >> 8) & 0xFF
    body[8] = (ack_sample >> 16) & 0xFF
    body[9] = (ack_sample >> 24) & 0xFF
    for i in range(N):
        d = duty[i]
        if d != d:  # np.nan_to_num: NaN -> 0, +-inf -> the largest float (clipped below)
            d = 0.0
        d = _min(_max(d, -1.0), 1.0)
        q = <int>rint(d * full_scale)
        body[10 + 2 * i] = q & 0xFF
        body[11 + 2 * i] = (q >> 8) & 0xFF
    cdef unsigned short crc = _crc16(body, 28)
    body[28] = crc & 0xFF
    body[29] = crc >> 8
    # COBS: each run of non-zero bytes prefixed by its length + 1, then the delimiter
    cdef unsigned char out[30 + 2 + 1]
    cdef int n_body = 30, code_at = 0, o = 1, code = 1
    for i in range(n_body):
        if body[i] == 0:
            out[code_at] = code
            code_at = o
            o += 1
            code = 1
        else:
            out[o] = body[i]
            o += 1
            code += 1
    out[code_at] = code
    out[o] = 0
    return (<char*>out)[:o + 1]


# ---------------------------------------------------------------------- STATE frame
cdef enum:
    STATE_BODY = 4 + 88 + 2  # header, payload, crc


cdef inline long _u32(const unsigned char* b) noexcept nogil:
    return (<long>b[0]) | (<long>b[1] << 8) | (<long>b[2] << 16) | (<long>b[3] << 24)


cdef inline int _i32(const unsigned char* b) noexcept nogil:
    return <int>(<unsigned int>_u32(b))


cdef inline int _u16(const unsigned char* b) noexcept nogil:
    return b[0] | (b[1] << 8)


def decode_state(const unsigned char[::1] chunk):
    """A complete, valid STATE frame's fields from its wire bytes (the delimiter
    excluded): (seq, payload, sample, timestamp_us, status, channel_faults, rx_errors,
    round_trip_us, encoder_counts, load_cell_raw), or None when ``chunk`` is anything
    else (another type, or a frame with any fault: the Python decoder then looks at it,
    and counts what is wrong).  What ``FrameDecoder`` gives for such a chunk (COBS, the
    declared length, the CRC, the type and its payload size), tested so."""
    cdef Py_ssize_t n = chunk.shape[0]
    cdef unsigned char body[STATE_BODY]
    cdef Py_ssize_t i = 0, o = 0, k
    cdef unsigned char code
    if n != STATE_BODY + 1:  # COBS adds one byte to a body shorter than 254
        return None
    # COBS decode (cobs.decode): each code byte c > 0 is followed by c - 1 data bytes,
    # then a zero unless c is 0xFF or it ends the chunk
    while i < n:
        code = chunk[i]
        if code == 0 or i + code > n:
            return None
        i += 1
        for k in range(code - 1):
            if chunk[i] == 0 or o >= STATE_BODY:
                return None
            body[o] = chunk[i]
            o += 1
            i += 1
        if code < 0xFF and i < n:
            if o >= STATE_BODY:
                return None
            body[o] = 0
            o += 1
    if o != STATE_BODY or body[0] != 0x82 or _u16(body + 2) != 88:
        return None
    if _crc16(body, STATE_BODY - 2) != _u16(body + STATE_BODY - 2):
        return None
    cdef const unsigned char* pl = body + 4
    counts_arr = np.empty(N, dtype=np.int64)
    raw_arr = np.empty(N, dtype=np.int64)
    cdef long long[::1] counts = counts_arr
    cdef long long[::1] raw = raw_arr
    for k in range(N):
        counts[k] = _i32(pl + 16 + 4 * k)
        raw[k] = _i32(pl + 52 + 4 * k)
    return (body[1], (<char*>pl)[:88], _u32(pl), _u32(pl + 4), _u16(pl + 8), _u16(pl + 10),
            _u16(pl + 12), _u16(pl + 14), counts_arr, raw_arr)
