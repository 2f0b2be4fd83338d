// Thin Arduino/Teensy/ESP32 sketch around the portable core: Serial at
// 115200 Bd (see the baud table of docs/bridge.md), Q every 10 ms. Replace
// read_q() and drive() with your sensors and actuators.
#include "sprout_device.h"

static sd_device dev;
static double q[3] = {0.4, 0.0, 0.0};

static void serial_write(void *, const char *b, size_t n) { Serial.write((const uint8_t *)b, n); }
static void read_q(double out[3]) { for (int i = 0; i < 3; i++) out[i] = q[i]; }
static void drive(const double u[3], double dt) { for (int i = 0; i < 3; i++) q[i] += dt * u[i]; }

void setup() {
  Serial.begin(115200);
  const double u_max[3] = {0.1, 0.5, 0.5};
  sd_init(&dev, "arduino", u_max, serial_write, nullptr);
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
    double m[3];
    read_q(m);
    sd_send_measurement(&dev, m, nullptr);
  }
}
