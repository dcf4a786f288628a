/* Example: a 7-joint KUKA iiwa 7 trajectory through the jaxsafe C path.
 *
 * Build (from the repository root):
 *   cc -O2 -std=c99 -Ijaxsafe/native examples/trajectory.c jaxsafe/native/jaxsafe.c -lm
 * Usage: ./a.out [freq_hz] [steps]   (default 10 Hz, 50 steps)
 *
 * From rest at 0 every joint follows a bang-bang action: +1 until it rests at
 * its upper limit (even the largest safe setpoint no longer moves it forward),
 * then -1 until it rests at the lower limit, and so on, each mapped onto the
 * safe range with jaxsafe_action_to_acceleration. Each
 * line is "k joint pos vel acc lo hi action status" for the state at decision
 * step k and the range computed there, %.17g so that it round-trips.
 */
#include <stdio.h>
#include <stdlib.h>

#include "jaxsafe.h"

#define N_JOINTS 7

int main(int argc, char **argv) {
    const double pos_max[N_JOINTS] = {2.96705972839, 2.09439510239, 2.96705972839, 2.09439510239,
                                      2.96705972839, 2.09439510239, 3.05432619099};
    const double vel_max[N_JOINTS] = {1.71042266695, 1.71042266695, 1.74532925199, 2.26892802759,
                                      2.44346095279, 3.14159265359, 3.14159265359};
    const double acc_max[N_JOINTS] = {15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0};
    double freq = argc > 1 ? atof(argv[1]) : 10.0;
    long steps = argc > 2 ? atol(argv[2]) : 50;
    double dt = 1.0 / freq;

    jaxsafe_prepared prep[N_JOINTS];
    for (int j = 0; j < N_JOINTS; ++j) {
        /* jerk limit: the whole acceleration range in one step (jerk_factor 1) */
        double jerk = 2.0 * acc_max[j] / dt;
        jaxsafe_limits lim = {-pos_max[j], pos_max[j], -vel_max[j], vel_max[j],
                              -acc_max[j], acc_max[j], -jerk, jerk};
        int err = jaxsafe_prepare(&lim, dt, &prep[j]);
        if (err != 0) {
            fprintf(stderr, "joint %d: invalid limits or dt (%d)\n", j, err);
            return 2;
        }
    }
    double pos[N_JOINTS] = {0}, vel[N_JOINTS] = {0}, acc[N_JOINTS] = {0};
    double action[N_JOINTS];
    for (int j = 0; j < N_JOINTS; ++j) action[j] = 1.0;
    double lo[N_JOINTS], hi[N_JOINTS];
    int status[N_JOINTS];
    int any = 0;
    for (long k = 0; k < steps; ++k) {
        any |= jaxsafe_range_n(prep, N_JOINTS, pos, vel, acc, lo, hi, status);
        for (int j = 0; j < N_JOINTS; ++j) {
            /* velocity at the next step if the range's end in the action's direction is taken */
            double v_hi = vel[j] + dt * (acc[j] + hi[j]) / 2.0;
            double v_lo = vel[j] + dt * (acc[j] + lo[j]) / 2.0;
            if (action[j] > 0 && v_hi <= 0) action[j] = -1.0;
            else if (action[j] < 0 && v_lo >= 0) action[j] = 1.0;
            printf("%ld %d %.17g %.17g %.17g %.17g %.17g %.17g %d\n", k, j, pos[j], vel[j],
                   acc[j], lo[j], hi[j], action[j], status[j]);
            double a_next = jaxsafe_action_to_acceleration(action[j], lo[j], hi[j]);
            jaxsafe_step(pos[j], vel[j], acc[j], a_next, dt, &pos[j], &vel[j]);
            acc[j] = a_next;
        }
    }
    return any == JAXSAFE_OK ? 0 : 1;
}
