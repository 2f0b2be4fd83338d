// Thin Arduino/Teensy/ESP32 sketch around the portable core: Serial at
// 115200 Bd (see the baud table of docs/bridge.md), Q every 10 ms. Replace
// read_q() and drive() with your sensors and actuators. SECTIONS is the
// robot's n (q = [s, theta_1, phi_1, ..., theta_n, phi_n]); it must match
// the scenario's proximal_lengths (n - 1 of them), or the bridge refuses it.
#include "sprout_device.h"

#define SECTIONS 1
#define DOF (2 * SECTIONS + 1)

static sd_device dev;
static double q[DOF] = {0.4};

static void serial_write(void *, const char *b, size_t n) { Serial.write((const uint8_t *)b, n); }
static void read_q(double out[DOF]) { for (int i = 0; i < DOF; i++) out[i] = q[i]; }
static void drive(const double *u, double dt) { for (int i = 0; i < DOF; i++) q[i] += dt * u[i]; }

void setup() {
  Serial.begin(115200);
  double u_max[DOF];
  u_max[0] = 0.1;                          // growth (m/s)
  for (int i = 1; i < DOF; i++) u_max[i] = 0.5; // bending rates (rad/s)
  sd_init(&dev, "arduino", SECTIONS, u_max, serial_write, nullptr);
}

void loop() {
  static uint32_t last = millis(), next_q = millis();
  char buf[64];
  size_t n = 0;
  while (Serial.available() && n < sizeof buf) buf[n++] = (char)Serial.read();
  if (n) sd_feed(&dev, buf, n, millis());
  sd_tick(&dev, millis());               // the 100 ms device watchdog
  uint32_t now = millis();
  drive(dev.u, (now - last) * 1e-3);     // u is 0 once the watchdog fired
  last = now;
  if ((int32_t)(now - next_q) >= 0) {
    next_q = now + 10;
    double m[DOF];
    read_q(m);
    sd_send_measurement(&dev, m, nullptr);
  }
}
