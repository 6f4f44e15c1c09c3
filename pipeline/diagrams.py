"""The thesis's schematics and block diagrams, drawn from code.

Figures ``dia-<chapter>-<n>`` (not data: ``fig-*`` are the data figures):
mechanical schematics 1.3, 2.3, 2.10, 2.16, 3.1; block diagrams 2.11, 3.13,
4.1, 5.4, C.1; the tuning sequence 4.2. The primitives are in
:mod:`pipeline.schematics`. Numbers: none.
"""

from __future__ import annotations

from . import schematics as sc
from .stage import Context, run_stage

MECH = dict(width=7.0, height=2.6, ylim=(-1.7, 1.7))


def two_mass(ax, m1: str, m2: str, k1: str | None, d1: str | None, k2: str, d2: str,
             T: str, q1: str, q2: str) -> None:
    """Wall (if `k1`), spring-damper, mass 1, spring-damper, mass 2, left to right."""
    x = 0.0
    if k1 is not None:
        sc.ground(ax, 0.0, -1.0, 1.0)
        sc.spring_damper(ax, 0.0, 2.0, 0.0, k1, d1)
        x = 2.0
    sc.mass(ax, x, -0.75, 1.4, 1.5, m1)
    sc.spring_damper(ax, x + 1.4, x + 3.4, 0.0, k2, d2)
    sc.mass(ax, x + 3.4, -0.75, 1.4, 1.5, m2)
    sc.coordinate(ax, x + 0.7, 1.0, q1)
    sc.coordinate(ax, x + 4.1, 1.0, q2)
    sc.load(ax, x + 0.7, -1.2, T)


def mechanical(ctx: Context) -> None:
    """Figures 1.3, 2.3, 2.10, 2.16 and 3.1."""
    fig, ax = sc.canvas(**MECH, xlim=(-0.6, 7.8))
    two_mass(ax, "$m_1$", "$m_2$", "$k_1$", "$d_1$", "$k_2$", "$d_2$", "$T$", "$u_1$", "$u_2$")
    ctx.savefig(fig, "dia-1-3")

    fig, ax = sc.canvas(**MECH, xlim=(-1.4, 6.4))
    two_mass(ax, "$I_1$", "$I_2$", None, None, "$K_{rod}$", "$d_2$", "$T$",
             r"$\theta_1$", r"$\theta_2$")
    ctx.savefig(fig, "dia-2-3")

    fig, ax = sc.canvas(width=4.2, height=2.6, xlim=(-0.6, 4.4), ylim=(-1.7, 1.7))
    sc.ground(ax, 0.0, -1.0, 1.0)
    sc.spring_damper(ax, 0.0, 2.0, 0.0, "$k_1$", "$d_1$")
    sc.mass(ax, 2.0, -0.75, 1.4, 1.5, "$I_1$")
    sc.coordinate(ax, 2.7, 1.0, r"$\theta_1$")
    sc.load(ax, 2.7, -1.2, "$T$")
    ctx.savefig(fig, "dia-2-10")

    fig, ax = sc.canvas(width=7.0, height=3.0, xlim=(-0.6, 7.8), ylim=(-2.3, 1.6))
    two_mass(ax, "$I_1$", "$I_2$", "$k_1$", "$d_1$", "$k_{rod}$", "$d_2$", "$T$",
             r"$\theta_1$", r"$\theta_2$")
    sc.bracket(ax, -0.3, 3.5, -1.75, "payload")
    sc.bracket(ax, 3.6, 6.9, -1.75, "TMD")
    ctx.savefig(fig, "dia-2-16")

    fig, ax = sc.canvas(width=7.0, height=3.0, xlim=(-0.6, 7.8), ylim=(-2.3, 1.6))
    two_mass(ax, "$I_1$", "$I_2$", "$k_1$", "$d_1$", "$k_{rod}$", "$d_2$", "$T$",
             r"$\theta_1$", r"$\theta_2$")
    sc.bracket(ax, 3.5, 5.5, -1.75,
               r"passive TMD: $J$ from the power $d_2(\dot\theta_1-\dot\theta_2)^2$")
    ctx.savefig(fig, "dia-3-1")


def payload_loop(ctx: Context) -> None:
    """Figure 2.11: the payload's plant H = Ampl Ke / (I1 s^2) under the controller C."""
    fig, ax = sc.canvas(width=7.6, height=2.6, xlim=(-0.3, 12.0), ylim=(-2.3, 1.9))
    b = sc.Blocks(ax)
    s = b.sum((1.2, 0.0), {"W": "+", "S": "−"})
    c = b.block((3.0, 0.0), "$C$", w=1.2)
    amp = b.block((5.3, 0.0), "Ampl", w=1.2)
    ke = b.block((7.3, 0.0), "$K_e$", w=1.0)
    pl = b.block((9.4, 0.0), r"$1/(I_1 s^2)$", w=1.6)
    b.wire((-0.1, 0.0), s.W, "$r$")
    b.wire(s.E, c.W)
    b.wire(c.E, amp.W, "$U$")
    b.wire(amp.E, ke.W, "$I$")
    b.wire(ke.E, pl.W, "$T$")
    b.wire(pl.E, (11.8, 0.0), r"$\theta_1$")
    b.dot((10.8, 0.0))
    b.wire((10.8, 0.0), (1.2, -1.4), shape="|-", arrow=False)
    b.wire((1.2, -1.4), s.S)
    b.frame(4.5, -0.85, 10.25, 1.35, "plant $H$")
    b.draw()
    ctx.savefig(fig, "dia-2-11")


def tmd_loop(ctx: Context) -> None:
    """Figure 3.13: payload and TMD, C passive (k_rod, d2) and C active (Kp2, D2)."""
    fig, ax = sc.canvas(width=8.4, height=6.6, xlim=(-0.4, 12.6), ylim=(-6.9, 3.2))
    b = sc.Blocks(ax)
    s1 = b.sum((2.5, 0.0), {"W": "+", "N": "−", "S": "−"})
    p1 = b.block((4.6, 0.0), r"$1/(I_1 s^2)$", w=1.6)
    b.wire((0.2, 0.0), s1.W, "$T$")
    b.wire(s1.E, p1.W)
    b.wire(p1.E, (12.4, 0.0), r"$\theta_1$")
    # the payload's own loop, above (right to left)
    c = b.block((9.6, 2.0), "$C$", w=1.2)
    ap = b.block((7.4, 2.0), "Ampl", w=1.2)
    kp = b.block((5.3, 2.0), "$K_e$", w=1.0)
    b.dot((11.2, 0.0))
    b.wire((11.2, 0.0), c.E, shape="|-")
    b.wire(c.W, ap.E, "$U_p$")
    b.wire(ap.W, kp.E, "$I_p$")
    b.wire(kp.W, s1.N, "$T_p$", shape="-|")
    # theta1 - theta2 and the passive part
    s3 = b.sum((8.8, -2.0), {"N": "+", "S": "−"})
    b.dot((8.8, 0.0))
    b.wire((8.8, 0.0), s3.N)
    cp = b.block((5.3, -2.0), r"$C_{passive}$: $k_{rod} + d_2 s$", w=2.8, h=0.9)
    b.wire(s3.W, cp.E, r"$\theta_1-\theta_2$")
    b.dot((2.5, -2.0))
    b.wire(cp.W, (2.5, -2.0), "$T_c$", arrow=False)
    b.wire((2.5, -2.0), s1.S)
    # the active part: the TMD's motor, its stator on the ground, drives I2 alone
    b.dot((8.0, -2.0))
    ca = b.block((6.1, -4.0), r"$C_{active}$: $K_{p2} + D_2 s$", w=2.8, h=0.9)
    at = b.block((3.5, -4.0), "Ampl", w=1.2)
    kt = b.block((1.7, -4.0), "$K_e$", w=1.0)
    b.wire((8.0, -2.0), ca.E, shape="|-")
    b.wire(ca.W, at.E, "$U_t$")
    b.wire(at.W, kt.E, "$I_t$")
    s2 = b.sum((1.0, -5.9), {"W": "+", "N": "+"})
    b.wire(kt.W, s2.N, "$T_t$", shape="-|")
    b.wire((2.5, -2.0), (0.0, -2.0), arrow=False)
    b.wire((0.0, -2.0), s2.W, shape="|-", k=1)
    p2 = b.block((3.7, -5.9), r"$1/(I_2 s^2)$", w=1.6)
    b.wire(s2.E, p2.W)
    b.wire(p2.E, (12.4, -5.9), r"$\theta_2$")
    b.dot((8.8, -5.9))
    b.wire((8.8, -5.9), s3.S)
    b.frame(0.95, -5.0, 4.4, -3.3, "TMD motor (stator grounded)", where="bottom")
    b.draw()
    ctx.savefig(fig, "dia-3-13")


def tuning_scheme(ctx: Context) -> None:
    """Figure 4.1: the simulation that gives J for the online optimization."""
    fig, ax = sc.canvas(width=8.4, height=4.0, xlim=(-0.3, 12.6), ylim=(-3.9, 2.1))
    b = sc.Blocks(ax)
    m = b.block((2.9, 0.0), "payload + TMD\n(Fig. 3.13)", w=2.6, h=2.2, fill="#f0f0f0")
    b.wire((0.0, 0.0), m.W, r"$T=\sin(2\pi f t)$")
    pd = b.block((6.6, 0.35), r"mean$(\tau\,\cdot\,\Delta\dot\theta)$", w=2.4, h=1.1)
    pin = b.block((6.6, -1.35), r"mean$(T\,\dot\theta_1)$", w=2.4, h=0.8)
    b.wire((4.2, 0.65), (5.4, 0.65), r"$\tau$")
    b.wire((4.2, 0.05), (5.4, 0.05), r"$\Delta\dot\theta$", loc="bottom")
    b.wire((4.2, -1.35), pin.W, r"$\dot\theta_1$")
    div = b.block((9.5, 0.35), r"$P_d\,/\,P_{in}$", w=1.4, h=0.9)
    b.wire(pd.E, div.W, "$P_d$")
    b.wire(pin.E, div.S, shape="-|")
    b.text((9.75, -0.6), "$P_{in}$", ha="left")
    b.wire(div.E, (12.3, 0.35), "$J$")
    opt = b.block((6.6, -3.0), "Gauss–Newton steps (4.3), (4.8)", w=4.6, h=0.8)
    b.dot((11.2, 0.35))
    b.wire((11.2, 0.35), opt.E, shape="|-")
    b.wire(opt.W, m.S, shape="-|")
    b.text((2.75, -2.0), "$K_{p2},\\ D_2$", ha="right")
    b.draw()
    ctx.savefig(fig, "dia-4-1")


def tuning_sequence(ctx: Context) -> None:
    """Figure 4.2: the order of the runs and the updates in one iteration."""
    fig, ax = sc.canvas(width=5.6, height=7.2, xlim=(-3.6, 4.4), ylim=(-10.0, 0.8))
    b = sc.Blocks(ax)
    steps = [
        ("initial $K_p$, $D_2$", "start"),
        (r"reference run: $J(K_p, D_2)$", "box"),
        (r"perturb $K_p$ by $\delta K_p$: run, $J(K_p+\delta K_p, D_2)$", "box"),
        (r"gradient $\partial J_k$, Hessian $H_k$; update $K_p$ by (4.3)", "box"),
        (r"perturb $D_2$ by $\delta D_2$: run, $J(K_p, D_2+\delta D_2)$", "box"),
        (r"gradient $\partial J_d$, Hessian $H_d$; update $D_2$ by (4.8)", "box"),
    ]
    elems = [b.step((0.0, -1.65 * i), t, w=6.4, h=0.85, kind=k) for i, (t, k) in enumerate(steps)]
    for a, c in zip(elems, elems[1:]):
        b.wire(a.S, c.N)
    last, ref = elems[-1], elems[1]
    b.wire(last.S, (0.0, -9.4), arrow=False)
    b.wire((0.0, -9.4), (3.9, -9.4), arrow=False)
    b.wire((3.9, -9.4), ref.E, shape="|-")
    b.text((3.95, -5.6), "next iteration", ha="left", rotation=90, fontsize=sc.FONT)
    b.draw()
    ctx.savefig(fig, "dia-4-2")


def energy_schemes(ctx: Context) -> None:
    """Figures 5.4 (partial and total energy) and C.1 (two data-acquisition systems)."""
    fig, ax = sc.canvas(width=8.4, height=4.2, xlim=(-0.4, 12.6), ylim=(-0.9, 4.2))
    b = sc.Blocks(ax)
    g = b.block((2.0, 3.2), r"amp$\cdot K_e$", w=1.5, h=0.8)
    b.wire((0.0, 3.2), g.W, "$U_2$")
    d1 = b.block((2.0, 1.5), "$s$", w=0.9, h=0.7)
    d2 = b.block((2.0, 0.1), "$s$", w=0.9, h=0.7)
    b.wire((0.0, 1.5), d1.W, r"$\theta_1$")
    b.wire((0.0, 0.1), d2.W, r"$\theta_2$")
    s = b.sum((3.7, 1.5), {"W": "+", "S": "−"})
    b.wire(d1.E, s.W)
    b.wire(d2.E, s.S, shape="-|")
    mul = b.block((6.4, 2.75), r"$\times$", w=0.8, h=1.3)
    b.wire(g.E, (6.0, 3.2), r"$\tau$")
    b.dot((4.7, 1.5))
    b.wire(s.E, (4.7, 1.5), arrow=False)
    b.wire((4.7, 1.5), (6.0, 2.3), shape="|-", k=0.5)
    b.text((5.05, 1.75), r"$\Delta\dot\theta$")
    dd = b.block((6.4, 0.1), r"$d_2\,(\Delta\dot\theta)^2$", w=1.6, h=0.8)
    b.wire((4.7, 1.5), dd.W, shape="|-")
    st = b.sum((8.1, 0.1), {"W": "+", "N": "+"})
    b.wire(dd.E, st.W)
    b.dot((8.1, 2.75))
    b.wire(mul.E, (8.1, 2.75), arrow=False)
    b.wire((8.1, 2.75), st.N)
    m1 = b.block((9.8, 2.75), "mean", w=1.1, h=0.7)
    m2 = b.block((9.8, 0.1), "mean", w=1.1, h=0.7)
    b.wire((8.1, 2.75), m1.W)
    b.wire(st.E, m2.W)
    b.wire(m1.E, (12.4, 2.75), "$E_{partial}$")
    b.wire(m2.E, (12.4, 0.1), "$E_{total}$")
    b.draw()
    ctx.savefig(fig, "dia-5-4")

    fig, ax = sc.canvas(width=8.4, height=4.0, xlim=(-0.4, 12.6), ylim=(-0.4, 5.0))
    b = sc.Blocks(ax)
    rig = b.block((2.2, 1.8), "payload + TMD\n(the rig)", w=2.8, h=2.6, fill="#f0f0f0")
    b.block((2.2, 4.3), "DAQ 1: runs the PD\ncontroller, drives $U_t$", w=4.0, h=1.0)
    b.wire((1.4, 3.8), (1.4, 3.1))
    b.wire((3.0, 3.1), (3.0, 3.8))
    b.text((1.3, 3.45), "$U_t$", ha="right")
    b.text((3.1, 3.45), r"$\theta_1,\ \theta_2$", ha="left")
    e2 = b.block((6.8, 1.8), "DAQ 2:\nmeasures", w=1.8, h=2.6)
    b.wire((3.6, 2.6), (5.9, 2.6), "$U_2$ (shunt)")
    b.wire((3.6, 1.0), (5.9, 1.0), r"$\theta_1,\ \theta_2$")
    calc = b.block((9.7, 1.8), r"$\tau=U_2\cdot$amp$\cdot K_e$" + "\n" +
                   r"mean$(\tau\,(\dot\theta_1-\dot\theta_2))$", w=3.0, h=1.3)
    b.wire(e2.E, calc.W)
    b.wire(calc.E, (12.4, 1.8), "$E_{total}$")
    b.draw()
    ctx.savefig(fig, "dia-C-1")


def main(ctx: Context) -> None:
    """Draw every diagram."""
    mechanical(ctx)
    payload_loop(ctx)
    tmd_loop(ctx)
    tuning_scheme(ctx)
    tuning_sequence(ctx)
    energy_schemes(ctx)


if __name__ == "__main__":
    run_stage("diagrams", main)
