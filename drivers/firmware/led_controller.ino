// gonio LED controller: reference firmware for the light-controller line protocol.
//
// DOCUMENTATION, NOT BUILT OR TESTED BY CI.  The behaviour it documents is what
// sim/light.py emulates and drivers/serial_light.py is tested against; see
// drivers/firmware/README.md for the protocol, the wiring and how to flash it.
//
// Board: an Arduino Uno / Nano (ATmega328P, 16 MHz) or any Arduino-core board
// with a PWM pin and an analogue input.
//   D9  -> PWM input (DIM / EN) of a constant-current LED driver (e.g. a Mean Well
//          LDD-H with PWM dimming, or a logic-level MOSFET for a small LED).
//          Timer 1 is set to 15.6 kHz fast PWM, 10 bit, so no flicker reaches
//          the camera at any exposure time.
//   A0 <- NTC 10k (B = 3950) on the LED's heat sink, in a divider with a 10k
//          resistor to 5 V (NTC to GND).
//
// Line protocol v1 (115200 8N1): "<seq> <body>*<CC>\n", CC = XOR of the bytes
// before '*' as two upper-case hex digits.  Replies carry the same <seq>:
// "OK [values]" or "ERR <code> <text>".  Unsolicited lines use seq 0: at boot,
// "0 BOOT GONIO-LED 1.0*CC".  See drivers/serial_light.py for the command table.

#include <Arduino.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char FIRMWARE[] = "GONIO-LED 1.0";
static const uint8_t PIN_PWM = 9;
static const uint8_t PIN_NTC = A0;
static const float OVERTEMP_C = 80.0f;
static const uint8_t FLAG_RESET = 0x01;
static const uint8_t FLAG_OVERTEMP = 0x02;
static const uint16_t PWM_TOP = 1023;  // 10-bit duty
static const uint8_t MAX_LINE = 64;

static bool led_on = false;
static uint16_t level_milli = 1000;  // 0..1000, the level in thousandths
static uint8_t flags = FLAG_RESET;   // set at every boot until the host sends CLEAR
static float temperature_c = 25.0f;

static char line[MAX_LINE + 1];
static uint8_t line_len = 0;
static bool line_overflow = false;

static uint8_t xor_of(const char *s, size_t n) {
  uint8_t x = 0;
  for (size_t i = 0; i < n; ++i) x ^= (uint8_t)s[i];
  return x;
}

static void send(unsigned seq, const char *body) {
  char out[MAX_LINE + 8];
  int n = snprintf(out, sizeof out, "%u %s", seq, body);
  if (n < 0 || n >= (int)sizeof out - 4) return;
  snprintf(out + n, sizeof out - n, "*%02X\n", xor_of(out, n));
  Serial.write(out);
}

static void apply_output() {
  uint32_t duty = led_on ? ((uint32_t)level_milli * PWM_TOP + 500) / 1000 : 0;
  OCR1A = (uint16_t)duty;
}

static float read_temperature() {
  // NTC to GND, 10k to 5 V: R = 10k * adc / (1023 - adc); Beta equation.
  int adc = analogRead(PIN_NTC);
  if (adc <= 0 || adc >= 1023) return NAN;  // open or shorted sensor
  float r = 10000.0f * adc / (1023.0f - adc);
  float inv_t = 1.0f / 298.15f + logf(r / 10000.0f) / 3950.0f;
  return 1.0f / inv_t - 273.15f;
}

static void format_level(char *out, size_t size) {
  snprintf(out, size, "%u.%03u", level_milli / 1000, level_milli % 1000);
}

static void format_temp(char *out, size_t size) {
  // avr-libc printf has no %f: tenths by hand
  long tenths = lroundf(temperature_c * 10.0f);
  snprintf(out, size, "%s%ld.%ld", tenths < 0 ? "-" : "", labs(tenths) / 10, labs(tenths) % 10);
}

// LEVEL's argument: "0", "1", "0.5", "0.500", "1.000"; thousandths or -1.
static int parse_level(const char *arg) {
  if (!arg || !*arg) return -1;
  long whole = 0, frac = 0, scale = 1000;
  const char *p = arg;
  if (*p < '0' || *p > '9') return -1;
  while (*p >= '0' && *p <= '9') whole = whole * 10 + (*p++ - '0');
  if (*p == '.') {
    ++p;
    while (*p >= '0' && *p <= '9') {
      scale /= 10;
      if (scale > 0) frac += (*p - '0') * scale;
      ++p;
    }
  }
  if (*p) return -1;
  long milli = whole * 1000 + frac;
  return (milli >= 0 && milli <= 1000) ? (int)milli : -1;
}

static void execute(unsigned seq, char *command) {
  char *word = strtok(command, " ");
  char *arg = strtok(NULL, " ");
  char *extra = strtok(NULL, " ");
  char reply[MAX_LINE];
  if (!word) return;
  bool no_args = (arg == NULL);
  if (!strcmp(word, "ID?") && no_args) {
    snprintf(reply, sizeof reply, "OK %s", FIRMWARE);
  } else if (!strcmp(word, "ON") && no_args) {
    if (flags & FLAG_OVERTEMP) {
      strcpy(reply, "ERR 4 over temperature; send CLEAR when cool");
    } else {
      led_on = true;
      apply_output();
      strcpy(reply, "OK");
    }
  } else if (!strcmp(word, "OFF") && no_args) {
    led_on = false;
    apply_output();
    strcpy(reply, "OK");
  } else if (!strcmp(word, "LEVEL")) {
    int milli = extra ? -1 : parse_level(arg);
    if (milli < 0) {
      strcpy(reply, "ERR 3 LEVEL takes one number in [0, 1]");
    } else {
      level_milli = (uint16_t)milli;
      apply_output();
      strcpy(reply, "OK");
    }
  } else if (!strcmp(word, "TEMP?") && no_args) {
    char t[12];
    format_temp(t, sizeof t);
    snprintf(reply, sizeof reply, "OK %s", t);
  } else if (!strcmp(word, "STATUS?") && no_args) {
    char l[8], t[12];
    format_level(l, sizeof l);
    format_temp(t, sizeof t);
    snprintf(reply, sizeof reply, "OK %s %s %s %02X", led_on ? "ON" : "OFF", l, t, flags);
  } else if (!strcmp(word, "CLEAR") && no_args) {
    flags &= ~FLAG_RESET;
    if (temperature_c < OVERTEMP_C) flags &= ~FLAG_OVERTEMP;
    strcpy(reply, "OK");
  } else if (!strcmp(word, "ID?") || !strcmp(word, "ON") || !strcmp(word, "OFF") ||
             !strcmp(word, "TEMP?") || !strcmp(word, "STATUS?") || !strcmp(word, "CLEAR")) {
    snprintf(reply, sizeof reply, "ERR 3 %s takes no argument", word);
  } else {
    snprintf(reply, sizeof reply, "ERR 2 unknown command %.16s", word);
  }
  send(seq, reply);
}

static void handle_line(char *text) {
  // "<seq> <body>*<CC>"; anything else has no sequence number to answer with
  char *star = strrchr(text, '*');
  char *space = strchr(text, ' ');
  if (!star || !space || space > star || space == text) return;
  for (char *p = text; p < space; ++p)
    if (*p < '0' || *p > '9') return;
  unsigned seq = (unsigned)strtoul(text, NULL, 10);
  uint8_t given = (uint8_t)strtoul(star + 1, NULL, 16);
  bool hex_ok = strlen(star + 1) == 2;
  uint8_t actual = xor_of(text, star - text);
  *star = '\0';
  if (!hex_ok || given != actual) {
    send(seq, "ERR 1 bad checksum");
    return;
  }
  execute(seq, space + 1);
}

void setup() {
  // Timer 1: fast PWM, TOP = ICR1 = 1023, non-inverting on OC1A (D9), no prescaler.
  pinMode(PIN_PWM, OUTPUT);
  TCCR1A = _BV(COM1A1) | _BV(WGM11);
  TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
  ICR1 = PWM_TOP;
  OCR1A = 0;  // dark until told otherwise
  Serial.begin(115200);
  float t = read_temperature();
  if (!isnan(t)) temperature_c = t;
  send(0, "BOOT GONIO-LED 1.0");
}

void loop() {
  static uint32_t last_sample_ms = 0;
  uint32_t now = millis();
  if (now - last_sample_ms >= 100) {  // 10 Hz, lightly filtered
    last_sample_ms = now;
    float t = read_temperature();
    if (isnan(t)) {
      t = OVERTEMP_C;  // a broken sensor is treated as hot: fail dark
    }
    temperature_c += 0.2f * (t - temperature_c);
    if (temperature_c >= OVERTEMP_C && led_on) {
      led_on = false;
      flags |= FLAG_OVERTEMP;
      apply_output();
    }
  }
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c == '\n') {
      line[line_len] = '\0';
      if (!line_overflow && line_len > 0) handle_line(line);
      line_len = 0;
      line_overflow = false;
    } else if (line_len < MAX_LINE) {
      line[line_len++] = c;
    } else {
      line_overflow = true;  // too long: not a line of the protocol; drop it
    }
  }
}
