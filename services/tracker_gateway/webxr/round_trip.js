// The page's estimate of its round trip to the gateway [ms], sent with every pose frame: the
// gateway takes half of it as the frame's transport age, and the IK drops frames older than its
// staleness limit. It is the median of the last pongs, so one pong delayed by a busy page or
// server does not make every frame until the next pong look old (the robot would hold).

export const RTT_SAMPLES = 5;

export class RoundTrip {
  constructor(samples = RTT_SAMPLES) {
    this.samples = samples;
    this.recent = [];
    this.ms = null;
  }

  // One pong's round trip [ms]; returns the estimate.
  add(sampleMs) {
    this.recent = [...this.recent.slice(1 - this.samples), sampleMs];
    const sorted = [...this.recent].sort((a, b) => a - b);
    this.ms = sorted[Math.floor(sorted.length / 2)];
    return this.ms;
  }
}
