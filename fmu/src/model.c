/* Equations of motion of the double inverted pendulum on a cart (Lagrange, docs/PHYSICS.md):
 *   M(q) q'' = rhs(q, q', F),  q = [x, theta1, theta2],  theta2 absolute.
 * The cart has an end stop at +-track_limit: arriving there is a plastic impact (the cart's
 * velocity is removed by an impulse, which also changes the link rates through the coupling),
 * and while the free dynamics push the cart into the stop it stays there with x'' = 0. */
#include <math.h>
#include "model.h"

typedef struct { double M11, M12, M13, M22, M23, M33, r1, r2, r3; } MassSystem;

/* The terms of the parameters alone, worked out once per model_advance rather than in each of
 * its 16 derivatives a step (the same expressions, so the same bits). */
typedef struct { double p1, p2, p3, M11, M22, M33; } Constants;

static void constants_of(const Params *p, Constants *k) {
    k->p1 = p->m1 * p->l1 + p->m2 * p->L1;
    k->p2 = p->m2 * p->l2;
    k->p3 = p->m2 * p->L1 * p->l2;
    k->M11 = p->Mc + p->m1 + p->m2;
    k->M22 = p->J1 + p->m1 * p->l1 * p->l1 + p->m2 * p->L1 * p->L1;
    k->M33 = p->J2 + p->m2 * p->l2 * p->l2;
}

static void mass_system(const Params *p, const Constants *k, const double q[6], double F,
                        MassSystem *ms) {
    const double th1 = q[1], th2 = q[2], dx = q[3], w1 = q[4], w2 = q[5];
    const double p1 = k->p1, p2 = k->p2, p3 = k->p3;
    const double s1 = sin(th1), c1 = cos(th1), s2 = sin(th2), c2 = cos(th2);
    /* the difference's by the angle-difference identities: a third of the sin/cos calls
     * (16 evaluations a 1 ms step), within 1e-16 of sin/cos(th1 - th2) */
    const double s12 = s1 * c2 - c1 * s2, c12 = c1 * c2 + s1 * s2;
    const double rel = w2 - w1; /* rate across the upper joint */

    ms->M11 = k->M11;
    ms->M12 = p1 * c1;
    ms->M13 = p2 * c2;
    ms->M22 = k->M22;
    ms->M23 = p3 * c12;
    ms->M33 = k->M33;
    ms->r1 = F - p->f * dx + p1 * s1 * w1 * w1 + p2 * s2 * w2 * w2;
    ms->r2 = p1 * p->g * s1 - p3 * s12 * w2 * w2 - p->b1 * w1 + p->b2 * rel;
    ms->r3 = p2 * p->g * s2 + p3 * s12 * w1 * w1 - p->b2 * rel;
}

/* Solve the symmetric 3x3 system by cofactors (M is positive definite). */
static void solve3(const MassSystem *ms, double a[3]) {
    const double c11 = ms->M22 * ms->M33 - ms->M23 * ms->M23;
    const double c12 = ms->M13 * ms->M23 - ms->M12 * ms->M33;
    const double c13 = ms->M12 * ms->M23 - ms->M13 * ms->M22;
    const double c22 = ms->M11 * ms->M33 - ms->M13 * ms->M13;
    const double c23 = ms->M12 * ms->M13 - ms->M11 * ms->M23;
    const double c33 = ms->M11 * ms->M22 - ms->M12 * ms->M12;
    const double det = ms->M11 * c11 + ms->M12 * c12 + ms->M13 * c13;
    a[0] = (c11 * ms->r1 + c12 * ms->r2 + c13 * ms->r3) / det;
    a[1] = (c12 * ms->r1 + c22 * ms->r2 + c23 * ms->r3) / det;
    a[2] = (c13 * ms->r1 + c23 * ms->r2 + c33 * ms->r3) / det;
}

/* Links only, cart held: [M22 M23; M23 M33] [a1; a2] = [r2; r3]. */
static void solve_links(const MassSystem *ms, double a[3]) {
    const double det = ms->M22 * ms->M33 - ms->M23 * ms->M23;
    a[0] = 0.0;
    a[1] = (ms->M33 * ms->r2 - ms->M23 * ms->r3) / det;
    a[2] = (ms->M22 * ms->r3 - ms->M23 * ms->r2) / det;
}

/* Accelerations into acc; returns 1 while the end stop holds the cart (x'' = 0), which it does
 * only as long as the free motion would push the cart into it. */
static int accelerations(const Params *p, const Constants *k, const PlantState *s, double F,
                         double acc[3]) {
    MassSystem ms;
    mass_system(p, k, s->q, F, &ms);
    solve3(&ms, acc);
    if (s->stop != 0 && acc[0] * s->stop >= 0.0) {
        solve_links(&ms, acc);
        return 1;
    }
    return 0;
}

static void derivative(const Params *p, const Constants *k, const PlantState *s, double F,
                       double dq[6]) {
    double acc[3];
    const int held = accelerations(p, k, s, F, acc);
    dq[0] = held ? 0.0 : s->q[3];
    dq[1] = s->q[4];
    dq[2] = s->q[5];
    dq[3] = acc[0];
    dq[4] = acc[1];
    dq[5] = acc[2];
}

/* Plastic impact at the stop: impulse P on the cart with M dq' = [P, 0, 0] and dx' -> 0. */
static void impact(const Params *p, const Constants *k, PlantState *s, int side) {
    MassSystem ms;
    mass_system(p, k, s->q, 0.0, &ms);
    ms.r1 = 1.0; ms.r2 = 0.0; ms.r3 = 0.0;
    double z[3]; /* first column of M^-1 */
    solve3(&ms, z);
    const double P = -s->q[3] / z[0];
    s->q[0] = side * p->track_limit;
    s->q[3] = 0.0;
    s->q[4] += z[1] * P;
    s->q[5] += z[2] * P;
    s->stop = side;
}

/* Butcher's 7-stage, 6th-order Runge-Kutta method with rational coefficients (Butcher 1964;
 * Hairer, Norsett & Wanner, Solving ODEs I, II.5). One 1 ms step of it is more accurate on
 * this plant than four RK4 steps of 0.25 ms (16 evaluations against 7): docs/PHYSICS.md. */
static void rk6_step(const Params *p, const Constants *c, PlantState *s, double F, double h) {
    static const double A[7][6] = {
        {0},
        {1.0 / 3},
        {0, 2.0 / 3},
        {1.0 / 12, 1.0 / 3, -1.0 / 12},
        {-1.0 / 16, 9.0 / 8, -3.0 / 16, -3.0 / 8},
        {0, 9.0 / 8, -3.0 / 8, -3.0 / 4, 1.0 / 2},
        {9.0 / 44, -9.0 / 11, 63.0 / 44, 18.0 / 11, 0, -16.0 / 11},
    };
    static const double B[7] = {11.0 / 120, 0, 27.0 / 40, 27.0 / 40, -4.0 / 15, -4.0 / 15,
                                11.0 / 120};
    double k[7][6];
    PlantState t = *s;
    derivative(p, c, s, F, k[0]);
    for (int st = 1; st < 7; st++) {
        for (int i = 0; i < 6; i++) {
            double sum = 0.0;
            for (int j = 0; j < st; j++) sum += A[st][j] * k[j][i];
            t.q[i] = s->q[i] + h * sum;
        }
        derivative(p, c, &t, F, k[st]);
    }
    for (int i = 0; i < 6; i++) {
        double sum = 0.0;
        for (int st = 0; st < 7; st++) sum += B[st] * k[st][i];
        s->q[i] += h * sum;
    }
}

/* The end stop's rules after a sub-step: leaving it, or arriving (the impact). */
static void end_stop(const Params *p, const Constants *c, PlantState *s) {
    if (s->stop != 0 && fabs(s->q[0]) < p->track_limit) s->stop = 0; /* left the stop */
    else if (s->q[0] > p->track_limit) impact(p, c, s, +1);
    else if (s->q[0] < -p->track_limit) impact(p, c, s, -1);
}

/* A sub-step in which the cart arrives at a stop or leaves it is taken again in this many
 * parts, so that the impact, or the release, lands within a quarter sub-step (0.25 ms at the
 * default 1 ms, as RK4's sub-steps had it), not up to a whole sub-step late. */
#define STOP_PARTS 4

void model_advance(const Params *p, PlantState *s, double F, double dt, int n) {
    const double h = dt / n;
    Constants c;
    constants_of(p, &c);
    for (int k = 0; k < n; k++) {
        const PlantState before = *s;
        rk6_step(p, &c, s, F, h);
        end_stop(p, &c, s);
        if (s->stop != before.stop) {
            *s = before;
            for (int j = 0; j < STOP_PARTS; j++) {
                rk6_step(p, &c, s, F, h / STOP_PARTS);
                end_stop(p, &c, s);
            }
        }
    }
}

const char *model_invalid_parameter(const Params *p, double substep, const char **rule) {
    /* Masses, lengths and limits must be positive; frictions and inertias non-negative. */
    struct { const char *name; double value; int may_be_zero; } checks[] = {
        {"Mc", p->Mc, 0}, {"m1", p->m1, 0}, {"m2", p->m2, 0},
        {"L1", p->L1, 0}, {"L2", p->L2, 0}, {"l1", p->l1, 0}, {"l2", p->l2, 0},
        {"J1", p->J1, 1}, {"J2", p->J2, 1}, {"f", p->f, 1}, {"b1", p->b1, 1}, {"b2", p->b2, 1},
        {"g", p->g, 1}, {"track_limit", p->track_limit, 0}, {"substep", substep, 0},
    };
    for (unsigned i = 0; i < sizeof checks / sizeof checks[0]; i++) {
        const double v = checks[i].value;
        if (!isfinite(v) || v < 0.0 || (v == 0.0 && !checks[i].may_be_zero)) {
            *rule = checks[i].may_be_zero ? "finite and not negative" : "finite and positive";
            return checks[i].name;
        }
    }
    if (p->l1 > p->L1) {
        *rule = "not beyond L1";
        return "l1";
    }
    if (p->l2 > p->L2) {
        *rule = "not beyond L2";
        return "l2";
    }
    return 0;
}
