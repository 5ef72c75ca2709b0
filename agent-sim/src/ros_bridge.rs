//! The ROS 2 bridge: shows a fleet to ROS 2 tools and takes goals from them, over the same
//! Zenoh network, as ROS 2's Zenoh middleware (`rmw_zenoh_cpp`) speaks ([`ntm_ros2`]).
//!
//! - Each drone's plan, as `nav_msgs/msg/Path` on `/<ns>/<drone>/plan`: one pose per
//!   plan row, in the site frame (metres, east-north-up; `frame_id` from the config), each
//!   stamped with the mission-clock time it is reached.
//! - The fleet, as `visualization_msgs/msg/MarkerArray` on `/<ns>/fleet`, a few times a
//!   second: per drone a sphere where it is, its plan's remainder as a line strip and its
//!   id as text (ids per drone, kept; an arrived drone's markers are deleted, once).
//! - Goals, as `geometry_msgs/msg/PoseStamped` on `/<ns>/<drone>/goal_pose` (RViz's
//!   "2D Goal Pose" tool publishes one): turned into a [`GoalCommand`] for that drone.
//!   A goal at or below the ground (a 2D goal) keeps the drone's present height.
//!
//! The node (`ntm_bridge`) and its endpoints declare the liveliness tokens ROS 2's graph
//! is made of, so that `ros2 topic list` and RViz's topic pickers see them.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use ntm_common::Scene;
use ntm_common::site::SiteFrame;
use ntm_net as net;
use ntm_ros2::msgs::{self, Marker, MarkerArray, PoseStamped, RosMessage};
use ntm_ros2::{Endpoint, EndpointInfo, Graph};
use ntm_wire::{self as wire, AgentMode, AgentState, FleetKeys, GoalCommand, Id, Limits, Plan, WIRE_VERSION};
use tokio_util::sync::CancellationToken;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::sample::Sample;

use crate::SimError;

/// Most drones the bridge shows: each has ROS endpoints and tokens, and anything on the
/// network can name a new id; beyond this many, new ids are not bridged.
pub const MAX_BRIDGED_DRONES: usize = 1024;

/// A validated bridge configuration.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// The fleet to bridge.
    pub fleet: Id,
    /// The ROS domain id (`ROS_DOMAIN_ID`).
    pub domain: u32,
    /// The topics' namespace (`ntm`: `/ntm/<drone>/plan`, ...), a ROS name chunk.
    pub namespace: String,
    /// The `frame_id` of every message: the site frame's name in the ROS user's TF tree.
    pub frame_id: String,
    /// Wall time between two fleet marker arrays.
    pub markers_every: Duration,
    /// The id the goal commands carry as their sender.
    pub operator: Id,
    /// Stop after this wall time.
    pub timeout: Option<Duration>,
}

/// What the bridge did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BridgeReport {
    /// Paths published.
    pub paths: u64,
    /// Marker arrays published.
    pub marker_arrays: u64,
    /// Goals taken from ROS and sent to drones.
    pub goals: u64,
    /// ROS goals refused (undecodable, another frame, an unknown drone, outside the volume).
    pub goals_refused: u64,
    /// ntm payloads that did not decode.
    pub undecodable: u64,
}

/// Bridges the fleet of `config` on `session` until `shutdown` or the timeout.
pub async fn run(
    session: &zenoh::Session,
    scene: &Scene,
    config: &BridgeConfig,
    shutdown: CancellationToken,
) -> Result<BridgeReport, SimError> {
    let keys = FleetKeys::new(&config.fleet);
    let states = session.declare_subscriber(keys.states()).with(net::queue()).await?;
    let plans = session.declare_subscriber(keys.plans()).with(net::queue()).await?;
    let goal_topics = format!("/{}/*/goal_pose", config.namespace);
    let graph = Graph::new(config.domain, &session.zid(), "ntm_bridge");
    let goals = session.declare_subscriber(graph.topic_key::<PoseStamped>(&goal_topics)).with(net::queue()).await?;
    let mut bridge = Bridge::new(session, scene, config, graph).await?;
    let mut ticker = tokio::time::interval(config.markers_every);
    let deadline = config.timeout.map(|t| tokio::time::Instant::now() + t);
    let timed_out = async {
        match deadline {
            Some(at) => tokio::time::sleep_until(at).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(timed_out);
    loop {
        let flow = tokio::select! {
            _ = shutdown.cancelled() => ControlFlow::Break(()),
            _ = &mut timed_out => ControlFlow::Break(()),
            s = states.recv_async() => bridge.on_ntm(s, Bridge::on_state).await,
            s = plans.recv_async() => bridge.on_ntm(s, Bridge::on_plan).await,
            s = goals.recv_async() => match s {
                Ok(s) => { bridge.on_goal(&s).await; ControlFlow::Continue(()) }
                Err(_) => ControlFlow::Break(()),
            },
            _ = ticker.tick() => { bridge.on_tick().await; ControlFlow::Continue(()) }
        };
        if flow.is_break() {
            break;
        }
    }
    Ok(bridge.report)
}

/// One ROS endpoint the bridge publishes on: its identity, publisher and graph token.
struct RosPublisher {
    info: EndpointInfo,
    publisher: Publisher<'static>,
    _token: LivelinessToken,
}

impl RosPublisher {
    async fn declare<M: RosMessage>(session: &zenoh::Session, graph: &Graph, topic: &str) -> Result<Self, SimError> {
        let info = graph.endpoint::<M>(Endpoint::Publisher, topic);
        let publisher = session.declare_publisher(info.key.clone()).await?;
        let _token = session.liveliness().declare_token(info.token.clone()).await?;
        Ok(Self { info, publisher, _token })
    }

    /// Publishes `msg` with its rmw_zenoh attachment; a failure is logged.
    async fn put<M: RosMessage>(&self, msg: &M) -> bool {
        let bytes = match ntm_ros2::encode(msg) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!("{e}");
                return false;
            }
        };
        let now_ns = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64);
        match self.publisher.put(bytes).attachment(self.info.attachment(now_ns)).await {
            Ok(()) => true,
            Err(e) => {
                tracing::warn!(key = %self.info.key, "publish failed: {e}");
                false
            }
        }
    }
}

/// What the bridge knows of one drone.
struct Drone {
    /// Its marker ids: 3 × its index (sphere, path, label).
    marker_base: i32,
    /// The `/<ns>/<drone>/plan` publisher.
    plan_pub: RosPublisher,
    /// The graph token of the bridge's subscription to `/<ns>/<drone>/goal_pose`.
    _goal_token: LivelinessToken,
    /// Where it was last (site m), and its mode.
    position_m: Option<[f64; 3]>,
    mode: AgentMode,
    /// Its latest plan's rows, `[mission s, x, y, z]` in site metres.
    plan_m: Vec<[f64; 4]>,
    /// The last goal command's `seq`.
    goal_seq: u64,
    /// Whether its markers were deleted (it arrived): nothing more is sent for it.
    markers_deleted: bool,
}

/// The bridge's state.
struct Bridge<'s> {
    session: &'s zenoh::Session,
    keys: FleetKeys,
    config: BridgeConfig,
    limits: Limits,
    frame: SiteFrame,
    graph: Graph,
    _node_token: LivelinessToken,
    fleet_pub: RosPublisher,
    drones: BTreeMap<Id, Drone>,
    /// ROS name chunk → drone, for goals (and for ids that meet in one name).
    by_name: BTreeMap<String, Id>,
    /// The latest mission time heard (s), for the markers' stamps.
    now_s: f64,
    report: BridgeReport,
}

impl<'s> Bridge<'s> {
    async fn new(
        session: &'s zenoh::Session,
        scene: &Scene,
        config: &BridgeConfig,
        graph: Graph,
    ) -> Result<Self, SimError> {
        let _node_token = session.liveliness().declare_token(graph.node_token()).await?;
        let fleet_pub =
            RosPublisher::declare::<MarkerArray>(session, &graph, &format!("/{}/fleet", config.namespace)).await?;
        Ok(Self {
            session,
            keys: FleetKeys::new(&config.fleet),
            config: config.clone(),
            limits: Limits::of(scene),
            frame: scene.site_frame(),
            graph,
            _node_token,
            fleet_pub,
            drones: BTreeMap::new(),
            by_name: BTreeMap::new(),
            now_s: 0.0,
            report: BridgeReport::default(),
        })
    }

    /// Decodes an ntm sample and hands it to `handle`; counts what does not decode.
    async fn on_ntm<M: wire::WireMessage, E>(
        &mut self,
        sample: Result<Sample, E>,
        handle: fn(&mut Self, M, Id) -> Option<Id>,
    ) -> ControlFlow<()> {
        let Ok(sample) = sample else { return ControlFlow::Break(()) };
        let Some(agent) = self.keys.agent_of(sample.key_expr().as_str()) else { return ControlFlow::Continue(()) };
        match wire::decode::<M>(&sample.payload().to_bytes(), &self.limits) {
            Ok(m) => {
                if let Err(e) = self.ensure_drone(&agent).await {
                    // Debug level: a stream of new ids must not flood the log.
                    tracing::debug!(%agent, "cannot bridge: {e}");
                } else if let Some(id) = handle(self, m, agent) {
                    self.publish_path(&id).await;
                }
            }
            Err(_) => self.report.undecodable += 1,
        }
        ControlFlow::Continue(())
    }

    /// Declares a drone's ROS endpoints the first time it is heard of.
    async fn ensure_drone(&mut self, agent: &Id) -> Result<(), SimError> {
        if self.drones.contains_key(agent) {
            return Ok(());
        }
        if self.drones.len() >= MAX_BRIDGED_DRONES {
            return Err(SimError::Config(format!("{MAX_BRIDGED_DRONES} drones are bridged already")));
        }
        let ros_name = ntm_ros2::topic_name(agent.as_str());
        if let Some(other) = self.by_name.get(&ros_name) {
            return Err(SimError::Config(format!("its ROS name {ros_name} is {other}'s already")));
        }
        let ns = &self.config.namespace;
        let plan_pub =
            RosPublisher::declare::<msgs::Path>(self.session, &self.graph, &format!("/{ns}/{ros_name}/plan")).await?;
        let goal = self.graph.endpoint::<PoseStamped>(Endpoint::Subscription, &format!("/{ns}/{ros_name}/goal_pose"));
        let _goal_token = self.session.liveliness().declare_token(goal.token).await?;
        let marker_base = 3 * self.drones.len() as i32;
        self.by_name.insert(ros_name, agent.clone());
        let drone = Drone {
            marker_base,
            plan_pub,
            _goal_token,
            position_m: None,
            mode: AgentMode::Waiting,
            plan_m: Vec::new(),
            goal_seq: 0,
            markers_deleted: false,
        };
        self.drones.insert(agent.clone(), drone);
        Ok(())
    }

    fn on_state(&mut self, st: AgentState, agent: Id) -> Option<Id> {
        if st.agent != agent {
            return None;
        }
        self.now_s = self.now_s.max(st.t_s);
        let frame = self.frame;
        let d = self.drones.get_mut(&agent)?;
        d.position_m = Some(frame.site_m_from_nu(st.position));
        d.mode = st.mode;
        None
    }

    /// A plan with rows (a follow, or a hold's braking) replaces the drone's path
    /// (published at once); others change nothing.
    fn on_plan(&mut self, plan: Plan, agent: Id) -> Option<Id> {
        if plan.agent != agent || plan.trajectory.is_empty() {
            return None;
        }
        let plan_m = plan.rows_site_m(&self.frame);
        self.drones.get_mut(&agent)?.plan_m = plan_m;
        Some(agent)
    }

    async fn publish_path(&mut self, agent: &Id) {
        let Some(d) = self.drones.get(agent) else { return };
        let header =
            |t_s: f64| msgs::Header { stamp: msgs::Time::from_secs(t_s), frame_id: self.config.frame_id.clone() };
        let poses =
            d.plan_m.iter().map(|r| PoseStamped { header: header(r[0]), pose: pose_at([r[1], r[2], r[3]]) }).collect();
        let path = msgs::Path { header: header(d.plan_m.first().map_or(self.now_s, |r| r[0])), poses };
        if d.plan_pub.put(&path).await {
            self.report.paths += 1;
        }
    }

    /// A ROS goal for one drone: checked, then sent as a goal command.
    async fn on_goal(&mut self, sample: &Sample) {
        match self.goal_command(sample) {
            Ok((agent, command)) => {
                let key = self.keys.goal(&agent);
                match wire::encode(&command) {
                    Ok(bytes) => match self.session.put(key, bytes).await {
                        Ok(()) => self.report.goals += 1,
                        Err(e) => tracing::warn!(%agent, "goal not sent: {e}"),
                    },
                    Err(e) => tracing::error!("{e}"),
                }
            }
            Err(why) => {
                self.report.goals_refused += 1;
                // Debug level: a ROS network full of bad goals must not flood the log.
                tracing::debug!(key = %sample.key_expr(), "goal refused: {why}");
            }
        }
    }

    fn goal_command(&mut self, sample: &Sample) -> Result<(Id, GoalCommand), String> {
        let topic = sample.key_expr().as_str();
        let name = topic.split('/').nth(2).ok_or("no drone in the topic")?;
        let agent = self.by_name.get(name).cloned().ok_or_else(|| format!("no drone is called {name} here"))?;
        let goal: PoseStamped = ntm_ros2::decode(&sample.payload().to_bytes()).map_err(|e| e.to_string())?;
        if goal.header.frame_id != self.config.frame_id {
            return Err(format!("frame {:?}, not {:?}", goal.header.frame_id, self.config.frame_id));
        }
        let d = self.drones.get_mut(&agent).ok_or("unknown drone")?;
        let p = goal.pose.position;
        let z_m = if p.z > 0.0 { p.z } else { d.position_m.map_or(p.z, |q| q[2]) };
        let goal_nu = self.frame.nu_from_site_m([p.x, p.y, z_m]);
        if !goal_nu.iter().all(|c| c.is_finite()) || !self.limits.bounds.contains(&wire::to_point(&goal_nu)) {
            return Err(format!("({}, {}, {z_m}) m is outside the flyable volume", p.x, p.y));
        }
        d.goal_seq += 1;
        let command = GoalCommand {
            v: WIRE_VERSION,
            agent: agent.clone(),
            seq: d.goal_seq,
            goal: goal_nu,
            operator: Some(self.config.operator.clone()),
        };
        Ok((agent, command))
    }

    /// The fleet's markers.
    async fn on_tick(&mut self) {
        if self.drones.is_empty() {
            return;
        }
        let header = msgs::Header { stamp: msgs::Time::from_secs(self.now_s), frame_id: self.config.frame_id.clone() };
        let mut markers = Vec::with_capacity(3 * self.drones.len());
        let size = 0.03 * self.frame.metres_per_unit; // the drones' separation, about
        for (id, d) in self.drones.iter_mut().filter(|(_, d)| !d.markers_deleted) {
            let marker = |offset: i32, kind: i32| Marker {
                header: header.clone(),
                ns: "ntm".into(),
                id: d.marker_base + offset,
                kind,
                action: if d.mode == AgentMode::Arrived { Marker::DELETE } else { Marker::ADD },
                ..Marker::default()
            };
            let Some(at) = d.position_m else { continue };
            let colour = match d.mode {
                AgentMode::Flying => msgs::ColorRgba { r: 0.1, g: 0.6, b: 1.0, a: 1.0 },
                AgentMode::Holding => msgs::ColorRgba { r: 1.0, g: 0.6, b: 0.0, a: 1.0 },
                _ => msgs::ColorRgba { r: 0.6, g: 0.6, b: 0.6, a: 1.0 },
            };
            markers.push(Marker {
                pose: pose_at(at),
                scale: msgs::Vector3 { x: size, y: size, z: size },
                color: colour,
                ..marker(0, Marker::SPHERE)
            });
            let ahead: Vec<msgs::Point> = d
                .plan_m
                .iter()
                .filter(|r| r[0] >= self.now_s)
                .map(|r| msgs::Point { x: r[1], y: r[2], z: r[3] })
                .collect();
            let points = std::iter::once(msgs::Point { x: at[0], y: at[1], z: at[2] }).chain(ahead).collect();
            markers.push(Marker {
                pose: msgs::Pose::default(),
                scale: msgs::Vector3 { x: size / 4.0, y: 0.0, z: 0.0 },
                color: msgs::ColorRgba { a: 0.6, ..colour },
                points,
                ..marker(1, Marker::LINE_STRIP)
            });
            markers.push(Marker {
                pose: pose_at([at[0], at[1], at[2] + size]),
                scale: msgs::Vector3 { x: 0.0, y: 0.0, z: size },
                color: msgs::ColorRgba { r: 1.0, g: 1.0, b: 1.0, a: 1.0 },
                text: id.to_string(),
                ..marker(2, Marker::TEXT_VIEW_FACING)
            });
            // Deleted once: the topic is reliable, and a viewer that comes later never
            // had them.
            d.markers_deleted = d.mode == AgentMode::Arrived;
        }
        if self.fleet_pub.put(&MarkerArray { markers }).await {
            self.report.marker_arrays += 1;
        }
    }
}

/// A pose at `p_m` (site metres), not rotated.
fn pose_at(p_m: [f64; 3]) -> msgs::Pose {
    msgs::Pose { position: msgs::Point { x: p_m[0], y: p_m[1], z: p_m[2] }, orientation: msgs::Quaternion::default() }
}
