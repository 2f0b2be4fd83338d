/* Host shim: runs the portable device core (sprout_device.c) behind a TCP
 * port, with a kinematic robot q += dt*u, so the test suite can run it as
 * the device against sprout-bridge. Usage: posix_shim [n [q0_0 ... q0_2n]]
 * (n sections, default 1; initial q default [0.4, 0, 0, ...]). With
 * SPROUT_SHIM_RAW=1 in the environment a one-section shim sends what a lab
 * measures instead of q: its tip (T frames, as a tracker would) and its
 * length (L frames, as an encoder would).
 * Prints "PORT <n>" on stdout once listening on 127.0.0.1; logs watchdog
 * trips and rejected lines on stderr. */
#define _POSIX_C_SOURCE 200809L
#include "sprout_device.h"
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <math.h>
#include <unistd.h>

/* Tip of one constant-curvature section (docs/model.md section 1). */
static void tip(const double *q, double *p) {
    double s = q[0], th = q[1], ph = q[2];
    double vr = fabs(th) < 1e-6 ? th / 2.0 : (1.0 - cos(th)) / th;
    double sc = fabs(th) < 1e-6 ? 1.0 : sin(th) / th;
    p[0] = s * cos(ph) * vr;
    p[1] = s * sin(ph) * vr;
    p[2] = s * sc;
}

static uint32_t now_ms(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint32_t)(t.tv_sec * 1000u + t.tv_nsec / 1000000);
}

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void tcp_write(void *ctx, const char *b, size_t n) {
    int fd = *(int *)ctx;
    while (n > 0) {
        ssize_t w = send(fd, b, n, MSG_NOSIGNAL);
        if (w <= 0) return; /* the read side notices the drop */
        b += w;
        n -= (size_t)w;
    }
}

int main(int argc, char **argv) {
    int sections = argc > 1 ? atoi(argv[1]) : 1;
    if (sections < 1 || sections > SD_MAX_SECTIONS) {
        fprintf(stderr, "sections must be 1..%d\n", SD_MAX_SECTIONS);
        return 2;
    }
    const int dof = 2 * sections + 1;
    const char *raw_env = getenv("SPROUT_SHIM_RAW");
    const int raw = raw_env && raw_env[0] == '1' && sections == 1;
    double q[SD_MAX_DOF] = {0.4};
    for (int i = 0; i < dof && i + 2 < argc; i++) q[i] = atof(argv[i + 2]);
    int ls = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    if (ls < 0 || bind(ls, (struct sockaddr *)&a, sizeof a) != 0 || listen(ls, 1) != 0) {
        perror("listen");
        return 1;
    }
    socklen_t al = sizeof a;
    getsockname(ls, (struct sockaddr *)&a, &al);
    printf("PORT %d\n", ntohs(a.sin_port));
    fflush(stdout);
    double u_max[SD_MAX_DOF];
    for (int i = 0; i < SD_MAX_DOF; i++) u_max[i] = 1.0;
    int fd = -1;
    sd_device d;
    sd_init(&d, "posix-shim", sections, u_max, tcp_write, &fd);
    uint32_t trips = 0, rejected = 0;
    for (;;) {
        fd = accept(ls, NULL, NULL);
        if (fd < 0) continue;
        int one = 1;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        sd_reset(&d);
        fprintf(stderr, "connected\n");
        double last = now_s(), next_q = last;
        for (;;) {
            struct pollfd p = {fd, POLLIN, 0};
            poll(&p, 1, 1);
            if (p.revents & (POLLIN | POLLHUP | POLLERR)) {
                char buf[512];
                ssize_t n = recv(fd, buf, sizeof buf, 0);
                if (n <= 0) break;
                sd_feed(&d, buf, (size_t)n, now_ms());
            }
            sd_tick(&d, now_ms());
            double t = now_s();
            for (int i = 0; i < dof; i++) q[i] += (t - last) * d.u[i];
            last = t;
            if (t >= next_q) {
                next_q = t + 0.010;
                if (raw) {
                    double p[3];
                    tip(q, p);
                    sd_send_tip(&d, 0, p);
                    sd_send_length(&d, 0, q[0]);
                } else {
                    sd_send_measurement(&d, q, NULL);
                }
            }
            if (d.watchdog_trips != trips) {
                trips = d.watchdog_trips;
                fprintf(stderr, "watchdog: stopped (trip %u)\n", trips);
            }
            if (d.rejected != rejected) {
                rejected = d.rejected;
                fprintf(stderr, "rejected lines: %u\n", rejected);
            }
        }
        close(fd);
        fd = -1;
        sd_reset(&d); /* link down: the robot stops */
        fprintf(stderr, "disconnected\n");
    }
}
