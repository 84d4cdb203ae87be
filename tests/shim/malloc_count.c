/* LD_PRELOAD malloc counter (issue 21, item 12): counts malloc, calloc, realloc,
 * posix_memalign, aligned_alloc and memalign calls per thread, and once every
 * MALLOC_COUNT_PERIOD_MS (default 1000) appends one line per thread to the file
 * MALLOC_COUNT_OUT:  <ms since start> <tid> <thread name> <calls so far>
 * Built by tests/tests/process_allocations.rs with `cc -shared -fPIC -O2`.
 * Uses glibc's __libc_* entry points (no dlsym, which may itself allocate) and
 * only system calls in the reporting thread (which allocates nothing). */
#define _GNU_SOURCE
#include <fcntl.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void *__libc_memalign(size_t, size_t);

#define SLOTS 512
static _Atomic unsigned long counts[SLOTS];
static int tids[SLOTS];
static _Atomic int nslots;
static __thread int slot __attribute__((tls_model("initial-exec"))) = -1;

static void count(void) {
    if (slot < 0) {
        int s = atomic_fetch_add(&nslots, 1);
        if (s >= SLOTS) s = SLOTS - 1; /* overflow: shared last slot */
        tids[s] = (int)syscall(SYS_gettid);
        slot = s;
    }
    atomic_fetch_add_explicit(&counts[slot], 1, memory_order_relaxed);
}

void *malloc(size_t n) { count(); return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { count(); return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { count(); return __libc_realloc(p, n); }
void *memalign(size_t a, size_t n) { count(); return __libc_memalign(a, n); }
void *aligned_alloc(size_t a, size_t n) { count(); return __libc_memalign(a, n); }
int posix_memalign(void **out, size_t a, size_t n) {
    count();
    void *p = __libc_memalign(a, n);
    if (!p) return 12; /* ENOMEM */
    *out = p;
    return 0;
}

static long now_ms(const struct timespec *t0) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (t.tv_sec - t0->tv_sec) * 1000 + (t.tv_nsec - t0->tv_nsec) / 1000000;
}

static void *reporter(void *arg) {
    const char *path = (const char *)arg;
    pthread_setname_np(pthread_self(), "malloc-count");
    const char *period_s = getenv("MALLOC_COUNT_PERIOD_MS");
    long period = period_s ? atol(period_s) : 1000;
    struct timespec t0, d = {period / 1000, (period % 1000) * 1000000};
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int fd = open(path, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
    if (fd < 0) return NULL;
    for (;;) {
        nanosleep(&d, NULL);
        long ms = now_ms(&t0);
        int n = atomic_load(&nslots);
        if (n > SLOTS) n = SLOTS;
        for (int i = 0; i < n; i++) {
            char name[64] = "?", p[64], line[160];
            snprintf(p, sizeof p, "/proc/self/task/%d/comm", tids[i]);
            int c = open(p, O_RDONLY | O_CLOEXEC);
            if (c >= 0) {
                ssize_t r = read(c, name, sizeof name - 1);
                close(c);
                if (r > 0) {
                    name[r] = 0;
                    char *nl = strchr(name, '\n');
                    if (nl) *nl = 0;
                    for (char *q = name; *q; q++) if (*q == ' ') *q = '_';
                } else {
                    strcpy(name, "?");
                }
            } else {
                strcpy(name, "(exited)");
            }
            int len = snprintf(line, sizeof line, "%ld %d %s %lu\n", ms, tids[i], name,
                               atomic_load(&counts[i]));
            if (len > 0 && write(fd, line, (size_t)len) < 0) break;
        }
    }
    return NULL;
}

__attribute__((constructor)) static void start(void) {
    const char *path = getenv("MALLOC_COUNT_OUT");
    if (!path) return;
    pthread_t t;
    pthread_attr_t a;
    pthread_attr_init(&a);
    pthread_attr_setdetachstate(&a, PTHREAD_CREATE_DETACHED);
    pthread_create(&t, &a, reporter, (void *)path);
    pthread_attr_destroy(&a);
}
