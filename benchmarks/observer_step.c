/*
 * Step time of the exported C observer in a C loop (no interpreter).
 *
 * Compiled with observer.c from `loadwatch export-c`; replays recorded
 * controller samples (row k of each array is sample k, matrices row-major)
 * through lw_dob_monitor_step (kind 0), lw_pi_monitor_step (1),
 * lw_momentum_monitor_step (2) or lw_kalman_monitor_step (3) and returns the time per
 * step of each repeat.  The sum of the estimates comes back as a checksum,
 * so the compiler cannot drop the work and the caller can compare it with
 * the numpy runtime's.
 */
#define _POSIX_C_SOURCE 199309L
#include <time.h>
#include "observer.h"

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}

int lw_bench_steps(int kind, long n_samples, int repeats, const double *q, const double *qdot,
                   const double *qdd_d, const double *tau_pid, const double *u,
                   const double *inertia, const double *coriolis, const double *gravity,
                   const double *static_friction, const double *coriolis_transposed,
                   double *ns_per_step, double *checksum)
{
    static lw_pi_monitor pi;
    static lw_dob_monitor dob;
    static lw_momentum_monitor mom;
    static lw_kalman_monitor kal;
    lw_sample s;
    int r;
    long k;
    for (r = 0; r < repeats; ++r) {
        double sum = 0.0, t0, t1;
        if (kind == 0) lw_dob_monitor_init(&dob);
        else if (kind == 1) lw_pi_monitor_init(&pi);
        else if (kind == 2) lw_momentum_monitor_init(&mom);
        else lw_kalman_monitor_init(&kal);
        t0 = now_ns();
        for (k = 0; k < n_samples; ++k) {
            long v = k * LW_N, m = k * LW_N * LW_N;
            s.q = q + v; s.qdot = qdot + v; s.qdd_d = qdd_d + v; s.tau_pid = tau_pid + v;
            s.u = u + v; s.inertia = inertia + m; s.coriolis = coriolis + v;
            s.gravity = gravity + v; s.static_friction = static_friction + v;
            s.coriolis_transposed = coriolis_transposed + v;
            if (kind == 0) {
                lw_dob_monitor_step(&dob, &s);
                sum += dob.obs.estimate[0];
            } else if (kind == 1) {
                lw_pi_monitor_step(&pi, &s);
                sum += pi.obs.estimate[0];
            } else if (kind == 2) {
                lw_momentum_monitor_step(&mom, &s);
                sum += mom.obs.estimate[0];
            } else {
                lw_kalman_monitor_step(&kal, &s);
                sum += kal.obs.estimate[0];
            }
        }
        t1 = now_ns();
        ns_per_step[r] = (t1 - t0) / (double)n_samples;
        checksum[r] = sum;
    }
    return 0;
}
