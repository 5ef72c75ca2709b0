//! ntm's cross-crate tests: one binary, one module per area.

/// The crate graph: dependencies point one way.
mod workspace;

/// The coordinator and swarms end to end over Zenoh on loopback.
mod fabric;

/// Delivery: a lagging subscriber loses no sample.
mod delivery;

/// Bad input on the wire: rejected with reasons; the coordinator stays up.
mod wire;

/// The fault-injecting proxy: delays, jitter and cuts as scripted.
mod proxy;

/// Slow, jittery and cut links between the drones and the router.
mod faults;

/// A sky split among several coordinators: approvals across borders, handovers.
mod regions;

/// The secured profile: mTLS and per-identity access control at the router.
mod secure;

/// The ROS 2 bridge: plans as ROS paths, goals from ROS.
mod ros;

/// Shared by the fabric and wire tests.
mod support;

/// The coordinator's plans as the simulated drones fly them, without the network.
mod flight;
