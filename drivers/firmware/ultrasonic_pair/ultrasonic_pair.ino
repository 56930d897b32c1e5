// ms3l sonar firmware: two HC-SR04 sensors on an Arduino (Uno/Nano, 5 V), read one after the
// other so neither hears the other's burst, one line per pair at 115200 baud:
//
//   $U,<seq>,<left_mm>,<right_mm>,<left_status>,<right_status>*<XOR checksum, 2 hex>\r\n
//
// status O = echo, N = no echo within 30 ms (nothing within ~5 m, or a surface at a steep angle
// that reflected the burst away: NOT free space), F = fault (the echo line was already high
// before the trigger: sensor unplugged or stuck). The protocol is documented in
// drivers/src/ultrasonic.rs; `ms3l-ultrasonic --port /dev/sonar` reads it.
//
// Wiring: left TRIG D2, ECHO D3; right TRIG D4, ECHO D5; VCC 5 V, GND. Speed of sound at 20 °C
// (58 µs per cm round trip); the driver works in mm.

const uint8_t TRIG[2] = {2, 4};
const uint8_t ECHO[2] = {3, 5};
const unsigned long ECHO_TIMEOUT_US = 30000UL;  // 30 ms: ~5 m, past the 4 m the sensors manage
const unsigned long SETTLE_MS = 10;             // let the previous burst's echoes die out

uint16_t seq = 0;

// One ranging: distance in mm and a status character.
void ping(uint8_t i, uint16_t *mm, char *status) {
  if (digitalRead(ECHO[i]) == HIGH) {  // still high from before: no working sensor
    *mm = 0;
    *status = 'F';
    return;
  }
  digitalWrite(TRIG[i], LOW);
  delayMicroseconds(2);
  digitalWrite(TRIG[i], HIGH);
  delayMicroseconds(10);  // ≥ 10 µs trigger pulse
  digitalWrite(TRIG[i], LOW);
  unsigned long us = pulseIn(ECHO[i], HIGH, ECHO_TIMEOUT_US);  // 0 on timeout
  if (us == 0) {
    *mm = 65535;
    *status = 'N';
  } else {
    *mm = (uint16_t)min(65534UL, (us * 10UL) / 58UL);  // 58 µs per cm
    *status = 'O';
  }
}

void setup() {
  for (uint8_t i = 0; i < 2; i++) {
    pinMode(TRIG[i], OUTPUT);
    digitalWrite(TRIG[i], LOW);
    pinMode(ECHO[i], INPUT);
  }
  Serial.begin(115200);
}

void loop() {
  uint16_t mm[2];
  char status[2];
  for (uint8_t i = 0; i < 2; i++) {  // alternating triggers
    ping(i, &mm[i], &status[i]);
    delay(SETTLE_MS);
  }
  char body[40];
  int n = snprintf(body, sizeof body, "U,%u,%u,%u,%c,%c", seq, mm[0], mm[1], status[0], status[1]);
  uint8_t sum = 0;
  for (int k = 0; k < n; k++) sum ^= (uint8_t)body[k];
  char line[48];
  snprintf(line, sizeof line, "$%s*%02X\r\n", body, sum);
  Serial.print(line);
  seq++;
  // Two pings of ≤ 30 ms plus settling: a line every ≈ 25–80 ms depending on the ranges.
}
