"""The feedforward, observer, LQR servo and fault latch of a scenario in one discrete update (DESIGN §7.4).

The per-block systems (``MultirateFeedforward`` or a tabulated baseline, ``DisturbanceObserver``,
``LqrServo``, ``FaultMonitor``) stay the reference: each has its update equation tested on its
own. Wired as blocks they cost 6–8 Python callbacks per sample T_s (events and output
calculations). ``FusedController`` runs their equations as **one** periodic update at T_s, with
the command and the logged signals as state output ports (no Python call between events). At
sample k, from the values held before the event (the per-block systems' pre-update context):

    x̂a⁻ = A_a x̂a + B_a u(k−1) (+ [w; 0]),  r = y(k) − C_a x̂a⁻,  x̂a ← x̂a⁻ + L r        (observer, §6)
    v ← v + T_s C_i (x̂ − x_r(k−1))   (bumpless reset where the design changes)          (servo, §7.1)
    f ← f or |r| > r̄ (this r), u_fb = −K_x (x̂ − x_r(k)) − K_v v − G_d d̂  (0 from f on with cut)
    u_ff = u_f(k),   u_cmd = u_ff + u_fb

with each block's schedule (the observer's prediction model of interval k−1 and gain of sample k,
the servo's design of sample k, the first event's pure correction) and tables (u_f, x_r, the
known increments w) as the blocks use them. The operations are the blocks' own, in their order,
so a fused run is bit-identical to the per-block run (tests/test_fused_controller.py).

Ports: in ``torque`` (m) the applied torque u(k−1) (after any saturation), in ``measured_angles``
(p) y(k); out ``command`` (m) u_ff + u_fb, ``signals`` (the state [x̂a, v, r, u_ff, u_fb, f];
``FusedLoop.slices`` names its parts).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import UserInputError

#: the parts of the fused state, in order (``u_cmd`` is a discrete state group of its own)
PARTS = ("xa", "v", "r", "u_ff", "u_fb", "flag", "u_cmd")


@dataclass
class FusedLoop:
    """The designs and tables of the per-block systems, per sample k = 0 … K−1 (K past the end of
    every table and schedule: beyond it every entry is constant, so k ≥ K uses k = K − 1 exactly).

    Observer: ``models`` [(A_a, B_a, L)] (the moving design first), ``pred[k]`` the prediction
    model of interval k−1 → k (−1: the first event's pure correction x̂a⁻ = x̂a), ``gain[k]`` the
    gain of sample k, ``C_a``, ``known[k]`` (K × n) the known increment added to x̂⁻ at k and
    ``has_known[k]`` whether one is added, ``xa0`` the prior. Servo: ``gains`` [(K_x, K_v)],
    ``mode[k]`` its design at sample k, ``switch[k]`` a bumpless reset at k (from ``mode[k−1]``),
    ``TC`` = T_s C_i, ``G_d`` (or None), ``v0``. Feedforward: ``U`` (K × m), ``X`` (K × n) held on
    [kT_s, (k+1)T_s). Fault latch: ``thresholds`` (p) and ``cut_feedback``.
    """

    period: float
    models: list
    pred: np.ndarray
    gain: np.ndarray
    C_a: np.ndarray
    known: np.ndarray
    has_known: np.ndarray
    xa0: np.ndarray
    gains: list
    mode: np.ndarray
    switch: np.ndarray
    TC: np.ndarray
    G_d: np.ndarray | None
    v0: np.ndarray
    U: np.ndarray
    X: np.ndarray
    thresholds: np.ndarray
    cut_feedback: bool
    feedforward: bool = True   # False: no feedforward torque (U = 0), the command is u_fb itself
    sizes: dict = field(init=False)

    def __post_init__(self):
        na, p = self.models[0][0].shape[0], self.C_a.shape[0]
        n, m = self.X.shape[1], self.U.shape[1]
        self.sizes = dict(xa=na, v=self.TC.shape[0], r=p, u_ff=m, u_fb=m, flag=1, u_cmd=m)
        self.num_states = n
        K = len(self.U)
        for name in ("pred", "gain", "known", "has_known", "mode", "switch", "X"):
            if len(getattr(self, name)) != K:
                raise UserInputError(f"FusedLoop: {name} has {len(getattr(self, name))} samples, U has {K}")

    @property
    def num_samples(self) -> int:
        return len(self.U)

    def slices(self) -> dict:
        """name → slice of the stacked state [xa, v, r, u_ff, u_fb, flag, u_cmd]."""
        out, start = {}, 0
        for name in PARTS:
            out[name] = slice(start, start + self.sizes[name])
            start += self.sizes[name]
        return out

    def torque(self, xa, v, x_ref, mode: int) -> np.ndarray:
        """u_fb of ``LqrServo._calc_torque``: −K_x (x̂ − x_r) − K_v v − G_d d̂."""
        n = self.num_states
        K_x, K_v = self.gains[mode]
        u = -(K_x @ (xa[:n] - x_ref)) - K_v @ v
        if self.G_d is not None:
            u -= self.G_d @ xa[n:]
        return u

    def initial_state(self) -> np.ndarray:
        """The state before the first event: the priors, the tables' first entries and the servo's
        torque on them (what the per-block systems' outputs hold at t = 0 before any event)."""
        s = self.slices()
        z = np.zeros(s["u_cmd"].stop)
        z[s["xa"]], z[s["v"]] = self.xa0, self.v0
        u_fb = self.torque(self.xa0, self.v0, self.X[0], int(self.mode[0]))
        z[s["u_ff"]], z[s["u_fb"]] = self.U[0], u_fb
        z[s["u_cmd"]] = 0.0 + self.U[0] + u_fb if self.feedforward else u_fb
        return z


def _matvec(M: np.ndarray):
    """x ↦ M @ x: ``M.dot`` for a C-contiguous M (BLAS gemv, equal to ``M @ x`` bit for bit and
    cheaper to call), else ``M @ x`` itself (for other strides the two may round differently)."""
    return M.dot if M.flags["C_CONTIGUOUS"] else M.__matmul__


def _keep_loop(system, loop: FusedLoop, reference_systems, readings=None) -> dict:
    """Keep ``loop``, its period and slices and the per-block ``reference_systems`` it was made
    from (their designs: analysis, certificates, bench) on a fused controller; returns the slices.
    ``readings`` = (width, first): the ``measured_angles`` port takes all ``width`` encoder
    readings and the loop measures the p = sizes["r"] channels from ``first`` on (the encoders'
    own output, without a demultiplexer: one system less to update at every integrator step);
    None: the port carries the p measured channels."""
    system.readings = readings
    if readings is None:
        system._readings = lambda context: system._measured.Eval(context)
    else:
        width, first = readings
        channels = slice(first, first + loop.sizes["r"])
        if not (0 <= first and channels.stop <= width):
            raise ValueError(f"readings {readings}: the {loop.sizes['r']} measured channels do not fit")
        system._readings = lambda context: system._measured.Eval(context)[channels]
    system.loop = loop
    system.reference_systems = dict(reference_systems or {})
    system.period = float(loop.period)
    system.slices = loop.slices()
    return system.slices


def measured_port_value(system, y, others: float = 0.0) -> np.ndarray:
    """What a fused controller's ``measured_angles`` port takes when its measured channels read y:
    y itself, or with ``readings`` = (width, first) the encoders' whole vector with y in the
    measured block and ``others`` in the channels it does not read (driving it by hand, tests)."""
    y = np.asarray(y, dtype=float)
    if y.size != system.loop.sizes["r"]:
        raise ValueError(f"{y.size} readings given; the controller measures {system.loop.sizes['r']} channels")
    if system.readings is None:
        return y
    width, first = system.readings
    full = np.full(width, float(others))
    full[first:first + y.size] = y
    return full


def _declare_state_and_ports(system, loop: FusedLoop) -> None:
    """A fused controller's state (``_internal`` [x̂a, v, r, u_ff, u_fb, f] and ``_command``, from
    ``loop.initial_state()``), its input ports ``torque`` and ``measured_angles``, its periodic
    update ``system._update`` at T_s and the state output ports ``command`` and ``signals``."""
    z0 = loop.initial_state()
    end = loop.slices()["u_cmd"].start
    system._internal = system.DeclareDiscreteState(BasicVector(z0[:end]))
    system._command = system.DeclareDiscreteState(BasicVector(z0[end:]))
    system._torque = system.DeclareVectorInputPort("torque", loop.sizes["u_ff"])
    width = loop.sizes["r"] if system.readings is None else system.readings[0]
    system._measured = system.DeclareVectorInputPort("measured_angles", width)
    system.DeclarePeriodicDiscreteUpdateEvent(system.period, 0.0, system._update)
    system.DeclareStateOutputPort("command", system._command)
    system.DeclareStateOutputPort("signals", system._internal)


def _sample(system, context) -> int:
    """The sample index k = t / T_s of the event, at most the tables' last (constant beyond)."""
    k = int(round(context.get_time() / system.period))
    return k if k <= system._last else system._last


class FusedController(LeafSystem):
    """One periodic update at T_s of the equations of the module doc (ports as documented there)."""

    def __init__(self, loop: FusedLoop, reference_systems: dict | None = None, readings=None):
        super().__init__()
        s = _keep_loop(self, loop, reference_systems, readings)
        n = loop.num_states
        self._n = n
        # per sample, as plain Python lists (cheaper to index than numpy arrays in the event), of
        # bound matrix-vector products (``_matvec``) of each design
        predictions = [(_matvec(A), _matvec(B)) for A, B, _ in loop.models]
        gains = [_matvec(L) for _, _, L in loop.models]
        servos = [(_matvec(K_x), _matvec(K_v)) for K_x, K_v in loop.gains]
        self._pred = [None if c < 0 else predictions[c] for c in loop.pred.tolist()]
        self._gain = [gains[c] for c in loop.gain.tolist()]
        self._known = [w if has else None for w, has in zip(loop.known, loop.has_known.tolist())]
        # the servo: products of the design of sample k, and at a switch the gain matrices of the
        # designs before and after (the bumpless reset is computed on the matrices themselves)
        modes, previous = loop.mode.tolist(), np.roll(loop.mode, 1).tolist()
        self._servo_mv = [(servos[mode], (loop.gains[old], loop.gains[mode]) if switch else None)
                          for mode, old, switch in zip(modes, previous, loop.switch.tolist())]
        self._U, self._X = loop.U, loop.X
        self._x_pre = loop.X[np.maximum(np.arange(loop.num_samples) - 1, 0)]
        self._last = loop.num_samples - 1
        self._C_a, self._TC = _matvec(loop.C_a), _matvec(loop.TC)
        self._G_d = None if loop.G_d is None else _matvec(loop.G_d)
        self._thresholds = np.asarray(loop.thresholds, dtype=float)
        self._threshold_list = self._thresholds.tolist()
        self._cut = bool(loop.cut_feedback)
        self._zero = np.zeros(loop.sizes["u_fb"])
        self._feedforward = bool(loop.feedforward)
        self._sl = (s["xa"], s["v"], s["r"], s["u_ff"], s["u_fb"], s["flag"].start)
        _declare_state_and_ports(self, loop)

    def _update(self, context, discrete_state):
        # The per-block systems' operations in their order; a matrix-vector product is ``M.dot``
        # where that is ``M @ x`` bit for bit (C-contiguous M, half the Python cost), else ``M @ x``.
        k = _sample(self, context)
        n = self._n
        s_xa, s_v, s_r, s_ff, s_fb, i_flag = self._sl
        z = context.get_discrete_state(self._internal).get_value()
        xa = z[s_xa]
        # observer (DisturbanceObserver._update)
        model = self._pred[k]
        if model is None:
            xp = xa.copy()
        else:
            xp = model[0](xa) + model[1](self._torque.Eval(context))
            w = self._known[k]
            if w is not None:
                xp[:n] += w
        r = self._readings(context) - self._C_a(xp)
        xa_new = xp + self._gain[k](r)
        # servo integral (LqrServo._update): pre-event estimate and reference
        (Kx1, Kv1), old = self._servo_mv[k]
        e = xa[:n] - self._x_pre[k]
        v_new = z[s_v] + self._TC(e)
        if old is not None:
            (Kx0, Kv0), (Kx1_, Kv1_) = old
            v_new = np.linalg.solve(Kv1_, (Kx0 - Kx1_) @ e + Kv0 @ v_new)
        # fault latch (FaultLatch): the latched flag or this update's residual over its threshold
        flag = z[i_flag]
        if flag <= 0.5:
            for value, bound in zip(r.tolist(), self._threshold_list):
                if abs(value) > bound:
                    flag = 1.0
                    break
        # torque on [k T_s, (k+1) T_s) (LqrServo._calc_torque, the gate, the torque sum)
        u_ff = self._U[k]
        if flag > 0.5 and self._cut:
            u_fb = self._zero
        else:
            u_fb = -(Kx1(xa_new[:n] - self._X[k])) - Kv1(v_new)
            if self._G_d is not None:
                u_fb -= self._G_d(xa_new[n:])
        discrete_state.get_mutable_vector(self._internal).SetFromVector(
            np.concatenate((xa_new, v_new, r, u_ff, u_fb, (flag,))))
        # the diagram's torque sum: Drake's Adder starts from zeros (0 + u_ff + u_fb, also in the sign of a zero)
        discrete_state.get_mutable_vector(self._command).SetFromVector(
            self._zero + u_ff + u_fb if self._feedforward else u_fb)


def fused_loop(feedforward, observer, servo, thresholds, cut_feedback: bool) -> FusedLoop:
    """The ``FusedLoop`` of the per-block systems ``feedforward`` (with ``held_tables``),
    ``observer`` (``DisturbanceObserver``), ``servo`` (``LqrServo``) and the fault latch's
    ``thresholds`` / ``cut_feedback``: their designs, schedules and tables exactly as their own
    events use them (``DisturbanceObserver._update``, ``LqrServo._update``)."""
    Ts = observer.period
    if abs(servo.period - Ts) > 1e-15 * Ts or abs(feedforward.T_s - Ts) > 1e-15 * Ts:
        raise UserInputError("fused controller: the feedforward, observer and servo must share T_s")
    rest_obs = observer._rest if observer._models is not None else None
    rest_servo = servo._rest
    table = observer._known_table
    lengths = [feedforward._last + 1, 0 if table is None else len(table) + 1,
               0 if rest_obs is None else len(rest_obs), 0 if rest_servo is None else len(rest_servo)]
    K = max(lengths) + 2
    k = np.arange(K)
    U, X, W = feedforward.held_tables(K)
    n = observer._n
    # observer: prediction model of interval k−1 → k and gain of sample k (its _update)
    if rest_obs is None:
        models = [(observer.A_a, observer.B_a, observer.L)]
        pred, gain = np.zeros(K, int), np.zeros(K, int)
    else:
        models = list(observer._models)
        kc = np.minimum(k, len(rest_obs) - 1)
        pred = rest_obs[np.maximum(kc - 1, 0)].astype(int)
        gain = rest_obs[kc].astype(int)
    known, has_known = np.zeros((K, n)), np.zeros(K, bool)
    if observer._prior_at_start:
        pred[0] = -1
    if table is not None:
        has_known = (k >= 1) & (k <= len(table))
        known[has_known] = table[k[has_known] - 1]
    elif observer._known is not None:
        known[:], has_known[:] = W[np.maximum(k - 1, 0)], True
    # servo: gains of sample k and the bumpless reset where the design changes (its _update)
    if rest_servo is None:
        gains = [(servo.K_x, servo.K_v)]
        mode, switch = np.zeros(K, int), np.zeros(K, bool)
    else:
        gains = list(servo._gains)
        mode = rest_servo[np.clip(k, 0, len(rest_servo) - 1)].astype(int)
        old = rest_servo[np.clip(k - 1, 0, len(rest_servo) - 1)].astype(int)
        switch = (k > 0) & (old != mode)
    xa0 = observer.CreateDefaultContext().get_discrete_state(observer._state_index).CopyToVector()
    v0 = servo.CreateDefaultContext().get_discrete_state(servo._v_index).CopyToVector()
    return FusedLoop(period=Ts, models=models, pred=pred, gain=gain, C_a=observer.C_a, known=known,
                     has_known=has_known, xa0=xa0,
                     gains=gains, mode=mode, switch=switch, TC=servo._TC, G_d=servo.G_d, v0=v0, U=U, X=X,
                     thresholds=np.asarray(thresholds, dtype=float), cut_feedback=bool(cut_feedback))


def affine_update_tables(loop: FusedLoop):
    """The fused update of ``loop`` as one affine map per sample (DESIGN §7.4):

        [x̂a⁺; v⁺; r; u_ff; u_fb; u_cmd] = W_j(k) [x̂a; v; u(k−1); y(k)] + c(k)

    (the fault flag apart). Returns (W, index, c): the distinct matrices ``W`` (a list), per
    sample k the index of its matrix and the affine term ``c`` (K × rows), the same equations as
    ``FusedController._update`` with the fault latch open, every product expanded. The matrix
    depends on the observer's prediction model and gain and the servo's design at k (a bumpless
    reset at a switch); the affine term on the tables u_f(k), x_r(k), x_r(k−1) and w(k)."""
    s = loop.slices()
    n, na, nv = loop.num_states, loop.sizes["xa"], loop.sizes["v"]
    p, m = loop.sizes["r"], loop.sizes["u_ff"]
    K = loop.num_samples
    I = np.eye(na)
    E = np.zeros((n, na))
    E[:, :n] = np.eye(n)
    F = np.zeros((na - n, na))
    F[:, n:] = np.eye(na - n)
    rows = s["u_cmd"].stop - 1            # the flag has no row
    rx = slice(0, na)
    rv = slice(na, na + nv)
    rr = slice(rv.stop, rv.stop + p)
    rff = slice(rr.stop, rr.stop + m)
    rfb = slice(rff.stop, rff.stop + m)
    rcmd = slice(rfb.stop, rfb.stop + m)
    cols = na + nv + m + p
    cx, cv, cu, cy = slice(0, na), slice(na, na + nv), slice(na + nv, na + nv + m), slice(na + nv + m, cols)
    previous_mode = np.roll(loop.mode, 1)
    keys = list(zip(loop.pred.tolist(), loop.gain.tolist(), loop.mode.tolist(), loop.switch.tolist(),
                    previous_mode.tolist()))
    matrices, index, seen = [], np.zeros(K, int), {}
    # per sample: the affine parts that multiply the tables, per matrix
    parts = []
    for k, key in enumerate(keys):
        if key not in seen:
            pred, gain, mode, switch, old = key
            if pred < 0:
                P, Q = I, np.zeros((na, m))
            else:
                P, Q = loop.models[pred][0], loop.models[pred][1]
            L = loop.models[gain][2]
            G = I - L @ loop.C_a
            Kx1, Kv1 = loop.gains[mode]
            if switch:
                Kx0, Kv0 = loop.gains[old]
                Vv = np.linalg.solve(Kv1, Kv0)
                Ve = np.linalg.solve(Kv1, (Kx0 - Kx1) + Kv0 @ loop.TC)
            else:
                Vv, Ve = np.eye(nv), loop.TC
            Kfb = Kx1 @ E + (0.0 if loop.G_d is None else loop.G_d @ F)
            W = np.zeros((rows, cols))
            W[rx, cx], W[rx, cu], W[rx, cy] = G @ P, G @ Q, L
            W[rv, cx], W[rv, cv] = Ve @ E, Vv
            W[rr, cx], W[rr, cu], W[rr, cy] = -loop.C_a @ P, -loop.C_a @ Q, np.eye(p)
            W[rfb] = -Kfb @ W[rx] - Kv1 @ W[rv]
            W[rcmd] = W[rfb]
            # the affine term: c = Cw w(k) + Cxp x_r(k−1) + Cx x_r(k) + Cu u_f(k)
            Sw = np.zeros((na, n))
            Sw[:n] = np.eye(n)
            Sw = Sw if pred >= 0 else np.zeros((na, n))     # the pure correction adds no w
            Cw = np.zeros((rows, n))
            Cw[rx], Cw[rr] = G @ Sw, -loop.C_a @ Sw
            Cxp = np.zeros((rows, n))
            Cxp[rv] = -Ve
            Cw[rfb] = -Kfb @ Cw[rx]
            Cxp[rfb] = -Kv1 @ Cxp[rv]
            Cx = np.zeros((rows, n))
            Cx[rfb] = Kx1
            Cw[rcmd], Cxp[rcmd], Cx[rcmd] = Cw[rfb], Cxp[rfb], Cx[rfb]
            seen[key] = len(matrices)
            matrices.append(np.ascontiguousarray(W))
            parts.append((Cw, Cxp, Cx))
        index[k] = seen[key]
    X_pre = loop.X[np.maximum(np.arange(K) - 1, 0)]
    known = np.where(loop.has_known[:, None], loop.known, 0.0)
    c = np.zeros((K, rows))
    for j, (Cw, Cxp, Cx) in enumerate(parts):
        at = index == j
        c[at] = known[at] @ Cw.T + X_pre[at] @ Cxp.T + loop.X[at] @ Cx.T
    c[:, rff] += loop.U
    if loop.feedforward:
        c[:, rcmd] += loop.U
    return matrices, index, c


class AffineFusedController(LeafSystem):
    """The equations of ``FusedController`` as one affine map per sample T_s (DESIGN §7.4):
    z⁺ = W_j(k) [x̂a; v; u(k−1); y(k)] + c(k) (``affine_update_tables``), then the fault latch
    f ← f or |r| > r̄ on this update's residual (with the cut: u_fb = 0, u_cmd = u_ff). One matrix-vector product per
    event instead of the blocks' dozen operations: equal to ``FusedController`` to rounding, not
    bit for bit. Same ports, state layout, ``loop``, ``slices`` and ``reference_systems``."""

    def __init__(self, loop: FusedLoop, reference_systems: dict | None = None, readings=None):
        super().__init__()
        s = _keep_loop(self, loop, reference_systems, readings)
        matrices, index, c = affine_update_tables(loop)
        self._W = [W.dot for W in matrices]
        self._index = index.tolist()
        self._c = c
        self._last = loop.num_samples - 1
        self._core = s["v"].stop                       # [x̂a; v]: the part the map reads
        self._flag = s["flag"].start
        self._r = s["r"]
        self._thresholds = loop.thresholds.tolist()
        self._cut = bool(loop.cut_feedback)
        self._ff, self._fb = s["u_ff"], s["u_fb"]
        self._end = s["u_cmd"].start
        assert self._flag == self._end - 1           # the flag closes the internal state
        m, p = loop.sizes["u_ff"], loop.sizes["r"]
        core = self._core
        self._s_core, self._s_torque = slice(0, core), slice(core, core + m)
        self._s_measured = slice(core + m, core + m + p)
        self._input = np.zeros(core + m + p)          # [x̂a; v; u(k−1); y(k)], reused by every event
        self._internal_value = np.zeros(self._end)
        _declare_state_and_ports(self, loop)

    def _update(self, context, discrete_state):
        k = _sample(self, context)
        z = context.get_discrete_state(self._internal).get_value()
        x = self._input
        x[self._s_core] = z[self._s_core]
        x[self._s_torque] = self._torque.Eval(context)
        x[self._s_measured] = self._readings(context)
        out = self._W[self._index[k]](x)
        out += self._c[k]
        flag = z[self._flag]
        if flag <= 0.5:
            for value, bound in zip(out[self._r].tolist(), self._thresholds):
                if abs(value) > bound:
                    flag = 1.0
                    break
        internal, end = self._internal_value, self._end
        if flag > 0.5 and self._cut:
            out[self._fb] = 0.0
            out[end - 1:] = out[self._ff]
        internal[:-1] = out[:end - 1]
        internal[-1] = flag
        discrete_state.get_mutable_vector(self._internal).SetFromVector(internal)
        discrete_state.get_mutable_vector(self._command).SetFromVector(out[end - 1:])
