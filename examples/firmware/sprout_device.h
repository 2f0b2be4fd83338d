/* Device side of the sprout-bridge protocol v2 (docs/bridge.md, section 3),
 * portable C99: no Arduino headers, no malloc, no I/O. The caller feeds
 * received bytes, calls sd_tick() with a millisecond clock, and sends what
 * the callbacks hand it. A robot of n sections (1..SD_MAX_SECTIONS) has
 * q = [s, theta_1, phi_1, ..., theta_n, phi_n]: 2n + 1 entries. */
#ifndef SPROUT_DEVICE_H
#define SPROUT_DEVICE_H
#include <stdint.h>
#include <stddef.h>

#define SD_VERSION 2
#define SD_MAX_SECTIONS 4
#define SD_MAX_DOF (2 * SD_MAX_SECTIONS + 1)
#define SD_MAX_LINE 272
#define SD_WATCHDOG_MS 100u

typedef enum { SD_IDLE = 0, SD_RUNNING = 1, SD_STOPPED = 2 } sd_state;

typedef struct {
    /* Send these bytes to the host (one whole frame, '\n' included). */
    void (*write)(void *ctx, const char *bytes, size_t n);
    void *ctx;
    const char *name;
    int sections;             /* n; 2n + 1 entries in q and u */
    double u_max[SD_MAX_DOF]; /* per-entry limit; u_s is also kept >= 0 */
    /* state */
    char line[SD_MAX_LINE];
    size_t len;
    int skipping;
    sd_state state;
    uint64_t ack;
    double u[SD_MAX_DOF];
    uint32_t last_cmd_ms;
    uint32_t rejected;
    uint32_t watchdog_trips;
} sd_device;

/* u_max: 2 * sections + 1 entries. */
void sd_init(sd_device *d, const char *name, int sections, const double *u_max,
             void (*write)(void *, const char *, size_t), void *ctx);
/* Connection opened / dropped: the robot stops either way. */
void sd_reset(sd_device *d);
/* Bytes from the host. */
void sd_feed(sd_device *d, const char *bytes, size_t n, uint32_t now_ms);
/* Apply the watchdog: call at least every few ms. */
void sd_tick(sd_device *d, uint32_t now_ms);
/* Send a Q frame with the measured q (2n + 1 entries; tip p if non-NULL). */
void sd_send_measurement(sd_device *d, const double *q, const double *p);
/* A device that cannot measure q sends its raw sensors instead (the
 * bridge estimates q; scenario [plant.sensors]): a T frame with a tracked
 * tip position p (3 entries, m) captured age_us ago, an L frame with the
 * everted length s (m) from an encoder. */
void sd_send_tip(sd_device *d, uint32_t age_us, const double *p);
void sd_send_length(sd_device *d, uint32_t age_us, double s);
/* An M frame: the tracked distal end p of section `section` (0-based,
 * every section but the last, whose end is the tip). */
void sd_send_marker(sd_device *d, uint32_t age_us, int section, const double *p);
/* XOR checksum of a frame body. */
uint8_t sd_checksum(const char *body, size_t n);
#endif
