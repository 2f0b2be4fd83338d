#include "sprout_device.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

uint8_t sd_checksum(const char *body, size_t n) {
    uint8_t c = 0;
    for (size_t i = 0; i < n; i++) c ^= (uint8_t)body[i];
    return c;
}

static void send_body(sd_device *d, const char *body) {
    char out[SD_MAX_LINE + 8];
    int n = snprintf(out, sizeof out, "$%s*%02X\n", body,
                     sd_checksum(body, strlen(body)));
    if (n > 0 && n < (int)sizeof out) d->write(d->ctx, out, (size_t)n);
}

static int dof(const sd_device *d) { return 2 * d->sections + 1; }

static void stop(sd_device *d) {
    for (int i = 0; i < SD_MAX_DOF; i++) d->u[i] = 0.0;
    d->ack = 0;
}

void sd_init(sd_device *d, const char *name, int sections, const double *u_max,
             void (*write)(void *, const char *, size_t), void *ctx) {
    memset(d, 0, sizeof *d);
    d->name = name;
    d->write = write;
    d->ctx = ctx;
    d->sections = sections < 1 ? 1 : (sections > SD_MAX_SECTIONS ? SD_MAX_SECTIONS : sections);
    for (int i = 0; i < dof(d); i++) d->u_max[i] = u_max[i];
    sd_reset(d);
}

void sd_reset(sd_device *d) {
    d->len = 0;
    d->skipping = 0;
    d->state = SD_IDLE;
    stop(d);
}

/* A finite decimal number; the whole field must parse. */
static int parse_num(const char *s, double *v) {
    char *end;
    if (*s == '\0') return 0;
    *v = strtod(s, &end);
    return *end == '\0' && isfinite(*v);
}

static int parse_u64(const char *s, uint64_t *v) {
    if (*s < '0' || *s > '9') return 0;
    uint64_t x = 0;
    for (; *s; s++) {
        if (*s < '0' || *s > '9') return 0;
        x = x * 10u + (uint64_t)(*s - '0');
    }
    *v = x;
    return 1;
}

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static void handle_line(sd_device *d, char *line, size_t n, uint32_t now_ms) {
    if (n > 0 && line[n - 1] == '\r') line[--n] = '\0';
    if (n < 4 || line[0] != '$' || line[n - 3] != '*') { d->rejected++; return; }
    int h = hexval(line[n - 2]), l = hexval(line[n - 1]);
    if (h < 0 || l < 0) { d->rejected++; return; }
    char *body = line + 1;
    size_t blen = n - 4;
    if (sd_checksum(body, blen) != (uint8_t)(h * 16 + l)) { d->rejected++; return; }
    body[blen] = '\0';
    char *f[4 + SD_MAX_DOF];
    int nf = 0;
    for (char *p = body; nf < 4 + SD_MAX_DOF;) {
        f[nf++] = p;
        char *c = strchr(p, ',');
        if (!c) break;
        *c = '\0';
        p = c + 1;
    }
    /* Hello $H,2,<n>: answer with our version and our n (the host
     * refuses a device of another n or version). */
    if (strcmp(f[0], "H") == 0 && nf >= 2) {
        char out[64];
        snprintf(out, sizeof out, "H,%d,%d,%s", SD_VERSION, d->sections, d->name);
        send_body(d, out);
        return;
    }
    /* $U,<seq>,<u_0>,...,<u_2n>: one field per entry of u. */
    if (strcmp(f[0], "U") == 0 && nf == 2 + dof(d)) {
        uint64_t seq;
        double u[SD_MAX_DOF];
        int ok = parse_u64(f[1], &seq);
        for (int i = 0; ok && i < dof(d); i++) ok = parse_num(f[2 + i], &u[i]);
        if (!ok) {
            d->rejected++;
            return;
        }
        for (int i = 0; i < dof(d); i++) {
            if (u[i] > d->u_max[i]) u[i] = d->u_max[i];
            if (u[i] < -d->u_max[i]) u[i] = -d->u_max[i];
        }
        if (u[0] < 0.0) u[0] = 0.0;
        for (int i = 0; i < dof(d); i++) d->u[i] = u[i];
        d->ack = seq; /* u = 0 is acked like any command */
        d->last_cmd_ms = now_ms;
        d->state = SD_RUNNING;
        return;
    }
    d->rejected++;
}

void sd_feed(sd_device *d, const char *bytes, size_t n, uint32_t now_ms) {
    for (size_t i = 0; i < n; i++) {
        char b = bytes[i];
        if (b == '\n') {
            if (!d->skipping && d->len > 0) {
                d->line[d->len] = '\0';
                handle_line(d, d->line, d->len, now_ms);
            }
            d->skipping = 0;
            d->len = 0;
        } else if (!d->skipping) {
            if (d->len + 1 >= SD_MAX_LINE) { /* overlong: drop to '\n' */
                d->len = 0;
                d->skipping = 1;
                d->rejected++;
            } else {
                d->line[d->len++] = b;
            }
        }
    }
}

void sd_tick(sd_device *d, uint32_t now_ms) {
    if (d->state == SD_RUNNING && (uint32_t)(now_ms - d->last_cmd_ms) > SD_WATCHDOG_MS) {
        stop(d);
        d->state = SD_STOPPED;
        d->watchdog_trips++;
    }
}

static double clampq(double v) {
    if (!isfinite(v)) return 0.0;
    return v > 100.0 ? 100.0 : (v < -100.0 ? -100.0 : v);
}

/* Append ",%.6f" of v to body (length *n). */
static void put_num(char *body, int *n, double v) {
    if (*n > 0 && *n < SD_MAX_LINE)
        *n += snprintf(body + *n, SD_MAX_LINE - (size_t)*n, ",%.6f", clampq(v));
}

void sd_send_measurement(sd_device *d, const double *q, const double *p) {
    char body[SD_MAX_LINE];
    int n = snprintf(body, sizeof body, "Q,%llu", (unsigned long long)d->ack);
    for (int i = 0; i < dof(d); i++) put_num(body, &n, q[i]);
    for (int i = 0; i < dof(d); i++) put_num(body, &n, d->u[i]);
    if (p)
        for (int i = 0; i < 3; i++) put_num(body, &n, p[i]);
    send_body(d, body);
}

void sd_send_tip(sd_device *d, uint32_t age_us, const double *p) {
    char body[SD_MAX_LINE];
    int n = snprintf(body, sizeof body, "T,%lu", (unsigned long)age_us);
    for (int i = 0; i < 3; i++) put_num(body, &n, p[i]);
    send_body(d, body);
}

void sd_send_length(sd_device *d, uint32_t age_us, double s) {
    char body[SD_MAX_LINE];
    int n = snprintf(body, sizeof body, "L,%lu", (unsigned long)age_us);
    put_num(body, &n, s);
    send_body(d, body);
}

void sd_send_marker(sd_device *d, uint32_t age_us, int section, const double *p) {
    char body[SD_MAX_LINE];
    int n = snprintf(body, sizeof body, "M,%lu,%d", (unsigned long)age_us, section);
    for (int i = 0; i < 3; i++) put_num(body, &n, p[i]);
    send_body(d, body);
}
