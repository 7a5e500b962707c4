/* The plant's physics: double inverted pendulum on a cart (see docs/PHYSICS.md for the equations).
 * No FMI types here, so the same code serves FMI 2 and FMI 3. */
#ifndef DIP_MODEL_H
#define DIP_MODEL_H

typedef struct {
    double Mc, m1, m2, L1, L2, l1, l2, J1, J2; /* kg, m, kg m^2 */
    double f, b1, b2;                          /* N s/m, N m s/rad */
    double g;                                  /* m/s^2 */
    double track_limit;                        /* m */
} Params;

/* q = [x, theta1, theta2, dx, dtheta1, dtheta2]; stop = -1/+1 while the cart rests against the
 * left/right end stop, 0 when free. */
typedef struct {
    double q[6];
    int stop;
} PlantState;

/* Advance the state by dt seconds with n equal RK4 sub-steps, force held constant. */
void model_advance(const Params *p, PlantState *s, double F, double dt, int n);

/* Name of the first invalid parameter, or 0 when all are valid; *rule says what it breaks. */
const char *model_invalid_parameter(const Params *p, double substep, const char **rule);

#endif
