/* The record format of the tests/c check programs (tests/test_native.py
 * writes it): 12 doubles per joint state, the 8 limits in jaxsafe_limits
 * order, then dt, pos, vel and acc. Include after jaxsafe.c. */
#ifndef JAXSAFE_TEST_RECORDS_H
#define JAXSAFE_TEST_RECORDS_H

#include <stdio.h>
#include <stdlib.h>

typedef struct {
    jaxsafe_limits lim;
    jaxsafe_prepared prep;
    double dt, pos, vel, acc;
} check_record;

/* The next record from stdin, prepared: 1, or 0 at the end of the input;
 * exits with status 2 on limits or dt that jaxsafe_prepare rejects. */
static int next_record(check_record *r) {
    double rec[12];
    if (fread(rec, sizeof(double), 12, stdin) != 12) return 0;
    jaxsafe_limits lim = {rec[0], rec[1], rec[2], rec[3], rec[4], rec[5], rec[6], rec[7]};
    r->lim = lim;
    r->dt = rec[8];
    r->pos = rec[9];
    r->vel = rec[10];
    r->acc = rec[11];
    if (jaxsafe_prepare(&r->lim, r->dt, &r->prep) != 0) exit(2);
    return 1;
}

#endif
