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
// Output, one line per conversion (the host calibrates, tares and timestamps):
//   fishdrake-hx711 ready gain=128     after every reset (the Uno resets on port open)
//   HX711,<raw>                        raw reading in counts, decimal, signed
// The "HX711," prefix lets the host reject lines cut by the reset or by lost bytes.
// Send 'p' to power the HX711 down and 'u' to power it up again.

const uint8_t PIN_DOUT = 3;    // HX711 DOUT -> Uno D3
const uint8_t PIN_PD_SCK = 2;  // HX711 PD_SCK <- Uno D2
const long SERIAL_BAUD = 57600;  // must match load_cell.baud in hw/rig.yaml
const uint8_t EXTRA_PULSES = 1;  // 1 -> channel A, gain 128

bool poweredDown = false;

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
  Serial.println(F("fishdrake-hx711 ready gain=128"));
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
      Serial.println(F("fishdrake-hx711 ready gain=128"));
    }
  }
  if (!poweredDown && digitalRead(PIN_DOUT) == LOW) {
    long raw = readHx711();
    Serial.print(F("HX711,"));
    Serial.println(raw);
  }
}
