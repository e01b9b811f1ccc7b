/* The fair scheduler's floor under a 1 kHz loop, with no Python and no project code: a thread
 * sleeps to absolute 1 ms deadlines (clock_nanosleep, CLOCK_MONOTONIC) and prints how late it
 * woke (p50, p99, max) and how many wake-ups were over 1 ms. Under normal scheduling it asks
 * for the fair scheduler's slice SLICE_NS (sched_setattr; 0: the default) and, with
 * TIMER_SLACK_NS set, for that timer slack (prctl), as the compiled loop does
 * (ehs_episodes/rt_loop.py, LoopScheduling); run it under `chrt -f 20` for SCHED_FIFO.
 * docs/live.md ("Normal scheduling: where the late periods came from") has its numbers.
 *
 *   cc -O2 -o /tmp/wakeup_probe bench/wakeup_probe.c
 *   TIMER_SLACK_NS=1 /tmp/wakeup_probe [SLICE_NS=100000] [WAKEUPS=5000]
 */
#define _GNU_SOURCE
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

struct sched_attr_v0 {  /* struct sched_attr, its first version (48 bytes) */
    uint32_t size, policy;
    uint64_t flags;
    int32_t nice;
    uint32_t priority;
    uint64_t runtime, deadline, period;
};

static int by_value(const void *a, const void *b) {
    long x = *(const long *)a, y = *(const long *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    long slice_ns = argc > 1 ? atol(argv[1]) : 100000;
    int n = argc > 2 ? atoi(argv[2]) : 5000;
    if (n <= 0) return 2;
    if (slice_ns > 0) {
        struct sched_attr_v0 attr;
        memset(&attr, 0, sizeof attr);
        attr.size = sizeof attr;
        attr.runtime = (uint64_t)slice_ns;  /* SCHED_OTHER: the slice asked for */
        if (syscall(SYS_sched_setattr, 0, &attr, 0) != 0) perror("sched_setattr");
    }
    const char *slack = getenv("TIMER_SLACK_NS");
    if (slack && prctl(PR_SET_TIMERSLACK, strtoul(slack, NULL, 10), 0, 0, 0) != 0)
        perror("prctl(PR_SET_TIMERSLACK)");
    long *late_ns = malloc((size_t)n * sizeof *late_ns);
    if (!late_ns) return 2;
    struct timespec due, now;
    clock_gettime(CLOCK_MONOTONIC, &due);
    for (int i = 0; i < n; i++) {
        due.tv_nsec += 1000000;
        if (due.tv_nsec >= 1000000000) { due.tv_nsec -= 1000000000; due.tv_sec++; }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &due, NULL);
        clock_gettime(CLOCK_MONOTONIC, &now);
        late_ns[i] = (now.tv_sec - due.tv_sec) * 1000000000L + now.tv_nsec - due.tv_nsec;
    }
    qsort(late_ns, (size_t)n, sizeof *late_ns, by_value);
    int over = 0;
    for (int i = 0; i < n; i++) over += late_ns[i] > 1000000;
    printf("slice %ld ns, timer slack %s ns: p50 %ld us, p99 %ld us, max %ld us, %d of %d over 1 ms\n",
           slice_ns, slack ? slack : "default", late_ns[n / 2] / 1000, late_ns[n * 99 / 100] / 1000,
           late_ns[n - 1] / 1000, over, n);
    free(late_ns);
    return 0;
}
