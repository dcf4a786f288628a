/* Latency of the jaxsafe C path: one 7-joint decision step per call.
 *
 * Usage: latency_bench STATES.bin N_CALLS OUT_TIMES.bin
 * STATES.bin: header {double freq; int64 n_states} then n_states * 7 * 3
 * doubles (pos[7], vel[7], acc[7] per state). The limits are the iiwa's at
 * freq (jerk factor 1). Each call runs jaxsafe_range_n over the 7 joints of
 * state (k mod n_states) and is timed alone with clock_gettime; the per-call
 * nanoseconds go to OUT_TIMES.bin (int64). Prints the timer's own overhead
 * (median of empty timed regions) and the mean of an untimed loop.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "jaxsafe.h"

#define NJ 7

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int cmp_i64(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s STATES.bin N_CALLS OUT_TIMES.bin\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "rb");
    if (!f) return 2;
    double freq;
    int64_t n_states;
    if (fread(&freq, sizeof freq, 1, f) != 1 || fread(&n_states, sizeof n_states, 1, f) != 1) return 2;
    double *states = malloc(sizeof(double) * (size_t)n_states * NJ * 3);
    if (!states || fread(states, sizeof(double), (size_t)n_states * NJ * 3, f) != (size_t)n_states * NJ * 3) return 2;
    fclose(f);
    long n_calls = atol(argv[2]);
    int64_t *times = malloc(sizeof(int64_t) * (size_t)n_calls);
    if (!times) return 2;

    const double pos_max[NJ] = {2.96705972839, 2.09439510239, 2.96705972839, 2.09439510239,
                                2.96705972839, 2.09439510239, 3.05432619099};
    const double vel_max[NJ] = {1.71042266695, 1.71042266695, 1.74532925199, 2.26892802759,
                                2.44346095279, 3.14159265359, 3.14159265359};
    const double acc_max[NJ] = {15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0};
    double dt = 1.0 / freq;
    jaxsafe_prepared prep[NJ];
    for (int j = 0; j < NJ; ++j) {
        double jerk = 2.0 * acc_max[j] / dt;
        jaxsafe_limits lim = {-pos_max[j], pos_max[j], -vel_max[j], vel_max[j],
                              -acc_max[j], acc_max[j], -jerk, jerk};
        if (jaxsafe_prepare(&lim, dt, &prep[j]) != 0) return 3;
    }
    double lo[NJ], hi[NJ], sink = 0.0;
    int status[NJ], flagged = 0;
    for (long k = 0; k < 10000; ++k) { /* warm-up */
        const double *s = states + (size_t)(k % n_states) * NJ * 3;
        jaxsafe_range_n(prep, NJ, s, s + NJ, s + 2 * NJ, lo, hi, status);
        sink += lo[0];
    }
    for (long k = 0; k < n_calls; ++k) {
        const double *s = states + (size_t)(k % n_states) * NJ * 3;
        int64_t t0 = now_ns();
        flagged |= jaxsafe_range_n(prep, NJ, s, s + NJ, s + 2 * NJ, lo, hi, status);
        int64_t t1 = now_ns();
        times[k] = t1 - t0;
        sink += hi[NJ - 1];
    }
    /* Timer overhead: empty timed regions. */
    int64_t *empty = malloc(sizeof(int64_t) * 100000);
    if (!empty) return 2;
    for (long k = 0; k < 100000; ++k) {
        int64_t t0 = now_ns();
        int64_t t1 = now_ns();
        empty[k] = t1 - t0;
    }
    qsort(empty, 100000, sizeof(int64_t), cmp_i64);
    /* Untimed loop: mean per call. */
    int64_t t0 = now_ns();
    for (long k = 0; k < n_calls; ++k) {
        const double *s = states + (size_t)(k % n_states) * NJ * 3;
        jaxsafe_range_n(prep, NJ, s, s + NJ, s + 2 * NJ, lo, hi, status);
        sink += lo[3];
    }
    int64_t t1 = now_ns();
    FILE *o = fopen(argv[3], "wb");
    if (!o || fwrite(times, sizeof(int64_t), (size_t)n_calls, o) != (size_t)n_calls) return 2;
    fclose(o);
    printf("timer_overhead_ns %lld\nuntimed_mean_ns %.3f\nflagged %d\nsink %g\n",
           (long long)empty[50000], (double)(t1 - t0) / (double)n_calls, flagged, sink);
    free(empty);
    free(times);
    free(states);
    return 0;
}
