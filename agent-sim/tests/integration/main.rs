//! The simulator's own tests: one binary, one module per area.

/// One drone without the network: plans, refusals, arrival.
mod drone;

/// What the simulator writes and reads: atomic outputs, scenario files, error chains.
mod files;
