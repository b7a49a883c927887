// fishdrake: HX711 load-cell amplifier on an Arduino Uno, streaming raw readings.
//
// Written from the HX711 datasheet facts (docs/hardware.md#hx711), no library:
//  - DOUT goes low when a conversion is ready;
//  - 24 clock pulses on PD_SCK shift the result out, MSB first, 24-bit two's complement;
//  - 1 extra pulse (25 in total) selects channel A, gain 128 for the NEXT conversion
//    (26 = channel B/32, 27 = channel A/64);
//  - PD_SCK must not stay high for more than 60 us, or the chip powers down;
//  - 10 samples/s with the RATE pin low (80 with it high).
//
// Output, one line per conversion (the host calibrates, tares and timestamps), line
// protocol 2 (docs/hardware.md#load-cell-stream):
//   fishdrake-hx711 ready gain=128 protocol=2   after every reset (the Uno resets on port open)
//   HX711,<seq>,<raw>,<CC>                      seq: conversions 0..65535, wrapping, from 0
//                                               after a reset; raw: the reading in counts,
//                                               decimal, signed; CC: CRC-8 (polynomial 0x07,
//                                               initial 0) of "HX711,<seq>,<raw>", 2 hex digits
// The "HX711," prefix and the CRC let the host reject lines cut by the reset or joined
// by lost bytes; a gap in seq tells it how many lines were lost. The host still reads
// the older "HX711,<raw>" lines (protocol 1), with a warning.
// Send 'p' to power the HX711 down and 'u' to power it up again.

const uint8_t PIN_DOUT = 3;    // HX711 DOUT -> Uno D3
const uint8_t PIN_PD_SCK = 2;  // HX711 PD_SCK <- Uno D2
const long SERIAL_BAUD = 57600;  // must match load_cell.baud in hw/rig.yaml
const uint8_t EXTRA_PULSES = 1;  // 1 -> channel A, gain 128

bool poweredDown = false;
uint16_t sequence = 0;  // conversions sent since the reset, wrapping at 65536

// CRC-8, polynomial x^8 + x^2 + x + 1 (0x07), initial value 0, MSB first.
uint8_t crc8(const char *text) {
  uint8_t crc = 0;
  for (; *text; text++) {
    crc ^= (uint8_t)*text;
    for (uint8_t bit = 0; bit < 8; bit++) {
      crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
    }
  }
  return crc;
}

long readHx711() {
  // Caller has seen DOUT low. Interrupts off so no pulse stretches past 60 us.
  uint32_t value = 0;
  noInterrupts();
  for (uint8_t i = 0; i < 24; i++) {
    digitalWrite(PIN_PD_SCK, HIGH);
    delayMicroseconds(1);
    value = (value << 1) | (digitalRead(PIN_DOUT) ? 1UL : 0UL);
    digitalWrite(PIN_PD_SCK, LOW);
    delayMicroseconds(1);
  }
  for (uint8_t i = 0; i < EXTRA_PULSES; i++) {
    digitalWrite(PIN_PD_SCK, HIGH);
    delayMicroseconds(1);
    digitalWrite(PIN_PD_SCK, LOW);
    delayMicroseconds(1);
  }
  interrupts();
  if (value & 0x800000UL) {
    value |= 0xFF000000UL;  // sign-extend the 24-bit two's complement
  }
  return (long)value;
}

void setup() {
  pinMode(PIN_PD_SCK, OUTPUT);
  pinMode(PIN_DOUT, INPUT);
  digitalWrite(PIN_PD_SCK, LOW);  // low = powered up, channel A / 128 after power-up
  Serial.begin(SERIAL_BAUD);
  Serial.println(F("fishdrake-hx711 ready gain=128 protocol=2"));
}

void sendReading(long raw) {
  char line[32];  // "HX711," + 5 + "," + 8 + NUL fits
  snprintf(line, sizeof(line), "HX711,%u,%ld", (unsigned)sequence, raw);
  char crc[4];
  snprintf(crc, sizeof(crc), ",%02X", crc8(line));
  Serial.print(line);
  Serial.println(crc);
  sequence++;  // uint16_t: wraps at 65536
}

void loop() {
  if (Serial.available() > 0) {
    char c = Serial.read();
    if (c == 'p') {
      digitalWrite(PIN_PD_SCK, HIGH);  // held high > 60 us: power down
      poweredDown = true;
    } else if (c == 'u') {
      digitalWrite(PIN_PD_SCK, LOW);
      poweredDown = false;
      Serial.println(F("fishdrake-hx711 ready gain=128 protocol=2"));
    }
  }
  if (!poweredDown && digitalRead(PIN_DOUT) == LOW) {
    sendReading(readHx711());
  }
}
