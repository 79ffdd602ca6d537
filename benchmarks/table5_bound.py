"""What the thrust limit alone allows of Table 5's 4-8 s MSE (Eq. 47).

    python benchmarks/table5_bound.py [STEP_S [W_X W_Z]]      (default 0.01 1 1; about 2 min)

Relaxation of the flight: a point mass p'' = a with |a + g e3| <= T_max/m (Table 1: 64.67 m/s^2;
the loop's bottom needs 67.06), the state at 4 s free, a piecewise constant over STEP_S, the MSE
over the samples 4..8 s; the motor lag and thrust rate, the minimum thrust, the attitude dynamics
and the noise dropped; y = 0 (a_y only tightens the disc). OSQP minimises W_X MSE_x + W_Z MSE_z
with the disc as tangent planes, added where the solution leaves it (cutting planes) until it
leaves it by less than 1e-7 relative. The result is then made exactly feasible and re-flown: each
acceleration scaled into the disc, the positions integrated again from the solution's state at
4 s (not OSQP's own, which hold the dynamics only to its tolerance), and the MSE taken of those.
So the figure is an upper bound of the relaxation's optimum: a point mass can do this well under
the thrust limit. Measured (docs/design/robust.md "The robust controller"): MSE
[6.3e-7, 0, 2.1e-6] m^2 at 10 ms, far below the paper's [2.4e-4, 0, 3.26e-4]: the thrust limit
does not keep a controller from the paper's cells. Nor does the motors' rate (k_m = 10 1/s),
which this bound leaves out: with it a point mass still flies the window at [1.2e-5, 0, 5.0e-5]
(docs/design/robust.md "Reference shaping"), and robust, shaping the reference to both limits, at
[8.9e-5, 1.2e-10, 1.1e-4] closed loop."""
import sys, numpy as np, scipy.sparse as sp, osqp
from quadmpc.scenarios import SCENARIOS
from quadmpc.vehicle import PAPER, G
h = float(sys.argv[1]) if len(sys.argv) > 1 else 0.01
wx, wz = (float(sys.argv[2]), float(sys.argv[3])) if len(sys.argv) > 3 else (1.0, 1.0)
ref = SCENARIOS["acrobatic"].make_reference()
n = int(round(4.0 / h)); ts = 4.0 + h * np.arange(n + 1)
D, _ = ref.sample_many(ts); r = D[0]; aref = D[2]
c = PAPER.thrust_max / PAPER.mass
N1 = n + 1
# per axis variables: p (N1), v (N1), a (n)  -> block size m = 3n+2; axes x (0), z (1)
m = 2 * N1 + n
def idx(ax, kind, j):
    return ax * m + {"p": 0, "v": N1, "a": 2 * N1}[kind] + j
nvar = 2 * m
diag = np.full(nvar, 1e-12); q = np.zeros(nvar)
for ax, col, w in ((0, 0, wx), (1, 2, wz)):
    for j in range(N1):
        diag[idx(ax, "p", j)] = 2 * w / N1 + 1e-12
        q[idx(ax, "p", j)] = -2 * w * r[j, col] / N1
P = sp.diags(diag, format="csc")
rows, cols, vals, lo, hi = [], [], [], [], []
e = 0
for ax in (0, 1):
    for j in range(n):   # p_{j+1} - p_j - h v_j - h^2/2 a_j = 0 ; v_{j+1} - v_j - h a_j = 0
        rows += [e] * 4; cols += [idx(ax, "p", j + 1), idx(ax, "p", j), idx(ax, "v", j), idx(ax, "a", j)]
        vals += [1, -1, -h, -h * h / 2]; lo.append(0); hi.append(0); e += 1
        rows += [e] * 3; cols += [idx(ax, "v", j + 1), idx(ax, "v", j), idx(ax, "a", j)]
        vals += [1, -1, -h]; lo.append(0); hi.append(0); e += 1
dyn = (rows, cols, vals, lo, hi, e)
u = aref[:-1][:, [0, 2]] + [0, G]
planes = [[u[j] / np.linalg.norm(u[j])] + [np.array([np.cos(t), np.sin(t)]) for t in np.linspace(0, 2 * np.pi, 12, endpoint=False)] for j in range(n)]
for it in range(40):
    rows, cols, vals, lo, hi, e = [list(x) if isinstance(x, list) else x for x in dyn]
    for j in range(n):
        for d in planes[j]:
            rows += [e, e]; cols += [idx(0, "a", j), idx(1, "a", j)]; vals += [d[0], d[1]]
            lo.append(-np.inf); hi.append(c - d[1] * G); e += 1
    A = sp.csc_matrix((vals, (rows, cols)), shape=(e, nvar))
    prob = osqp.OSQP()
    prob.setup(P, q, A, np.array(lo, float), np.array(hi, float), eps_abs=1e-9, eps_rel=1e-9, max_iter=100000,
               polishing=True, verbose=False)
    res = prob.solve(); x = res.x
    ax_, az_ = x[[idx(0, "a", j) for j in range(n)]], x[[idx(1, "a", j) for j in range(n)]]
    nrm = np.hypot(ax_, az_ + G); viol = nrm / c - 1
    px = x[[idx(0, "p", j) for j in range(N1)]]; pz = x[[idx(1, "p", j) for j in range(N1)]]
    mx, mz = np.mean((px - r[:, 0]) ** 2), np.mean((pz - r[:, 2]) ** 2)
    print(f"round {it}: MSE x {mx:.4e}, z {mz:.4e}, sum(w) {wx*mx+wz*mz:.4e}; worst disc violation {viol.max():.2e}; {res.info.status}", flush=True)
    if viol.max() < 1e-7:
        break
    for j in np.nonzero(viol > 1e-7)[0]:
        planes[j].append(np.array([ax_[j], az_[j] + G]) / nrm[j])
# exactly feasible: scale into the disc, integrate again, measure
scale = np.minimum(1.0, c / nrm)
a2 = np.stack([ax_ * scale, (az_ + G) * scale - G], axis=1)
p = np.array([x[idx(0, "p", 0)], x[idx(1, "p", 0)]]); v = np.array([x[idx(0, "v", 0)], x[idx(1, "v", 0)]])
P_ = [p.copy()]
for j in range(n):
    p = p + h * v + 0.5 * h * h * a2[j]
    v = v + h * a2[j]
    P_.append(p.copy())
P_ = np.array(P_)
err = P_ - r[:, [0, 2]]
print(f"feasible (|a + g| <= {c:.4f} m/s^2 at every step, max {np.max(np.hypot(a2[:, 0], a2[:, 1] + G)):.4f}): "
      f"MSE over 4-8 s [x, y, z] = [{np.mean(err[:, 0] ** 2):.3e}, 0, {np.mean(err[:, 1] ** 2):.3e}] m^2 "
      f"(the paper: [2.4e-4, 0, 3.26e-4])")
