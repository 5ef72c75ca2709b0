//! The ROS 2 bridge on the fabric: a drone's plan comes out as a `nav_msgs/Path` in metres
//! on its rmw_zenoh key (with its attachment), and a `geometry_msgs/PoseStamped` goal put
//! on the drone's `goal_pose` key redirects it: its next plan ends at the goal, and every
//! drone still arrives without a collision. (CI's `scripts/check_ros2.py` checks the same
//! bytes against rosbags, an independent CDR implementation.)

use std::time::Duration;

use ntm_agent_sim::ros_bridge::{self, BridgeConfig};
use ntm_ros2::msgs::{self, PoseStamped};
use ntm_tests::{Fabric, RunningCoordinator, Z, within};
use ntm_wire::Id;
use tokio_util::sync::CancellationToken;

use crate::fabric::{assert_clean, spawn_flight};
use crate::support::{SERIAL, coordinator_config, missions, planner, scene, swarm_config};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ros_sees_the_plans_and_its_goal_redirects_a_drone() -> anyhow::Result<()> {
    let _serial = SERIAL.lock().await;
    let fabric = Fabric::start().await?;
    let coordinator = RunningCoordinator::start(&fabric, coordinator_config("fros"), planner()).await?;
    let (bridge_session, ros) = (fabric.session().await?, fabric.session().await?);
    let config = BridgeConfig {
        fleet: Id::try_from("fros")?,
        domain: 0,
        namespace: "ntm".into(),
        frame_id: "map".into(),
        markers_every: Duration::from_millis(200),
        operator: Id::try_from("test-operator")?,
        timeout: None,
    };
    let stop_bridge = CancellationToken::new();
    let bridge = {
        let stop = stop_bridge.clone();
        tokio::spawn(async move {
            let report = ros_bridge::run(&bridge_session, &scene().0, &config, stop).await;
            (report, bridge_session)
        })
    };
    // As a ROS node would: subscribe to one drone's path by its rmw_zenoh key.
    let graph = ntm_ros2::Graph::new(0, &ros.zid(), "test_node");
    let drone = "p000";
    let paths = ros.declare_subscriber(graph.topic_key::<msgs::Path>(&format!("/ntm/{drone}/plan"))).await.z()?;
    let mut config = swarm_config("fros", missions(3, 7, "p"));
    config.speedup = 2.0; // slow enough that the goal comes while the drone flies
    let sessions = fabric.sessions(3).await?;
    let flight = spawn_flight(sessions, config);

    let frame = scene().0.site_frame();
    let first = within(Duration::from_secs(60), "a path", paths.recv_async()).await?.z()?;
    assert!(first.attachment().is_some_and(|a| a.len() == 33), "an rmw_zenoh attachment");
    let path: msgs::Path = ntm_ros2::decode(&first.payload().to_bytes())?;
    assert_eq!(path.header.frame_id, "map");
    assert!(path.poses.len() >= 2);
    let m = frame.metres_per_unit;
    assert!(path.poses.iter().all(|p| p.pose.position.x.abs() <= m && p.pose.position.z <= m), "metres");

    // A goal from ROS, above the roofs (free), in metres.
    let goal_m = [0.8 * m, -0.8 * m, 0.85 * m];
    let goal = PoseStamped {
        header: msgs::Header { stamp: msgs::Time::default(), frame_id: "map".into() },
        pose: msgs::Pose {
            position: msgs::Point { x: goal_m[0], y: goal_m[1], z: goal_m[2] },
            orientation: msgs::Quaternion::default(),
        },
    };
    let goal_pub = graph.endpoint::<PoseStamped>(ntm_ros2::Endpoint::Publisher, &format!("/ntm/{drone}/goal_pose"));
    ros.put(goal_pub.key.clone(), ntm_ros2::encode(&goal)?).attachment(goal_pub.attachment(0)).await.z()?;
    let end = within(Duration::from_secs(60), "a path to the ROS goal", async {
        loop {
            let s = paths.recv_async().await.z()?;
            let path: msgs::Path = ntm_ros2::decode(&s.payload().to_bytes())?;
            let end = path.poses.last().map(|p| p.pose.position).unwrap_or_default();
            if (end.x - goal_m[0]).abs() < 0.01 * m && (end.y - goal_m[1]).abs() < 0.01 * m {
                return anyhow::Ok(end);
            }
        }
    })
    .await??;
    assert!((end.z - goal_m[2]).abs() < 0.01 * m, "{end:?}");

    let (report, sessions) = within(Duration::from_secs(300), "the swarm", flight).await??;
    let report = report?;
    assert_clean(&report);
    assert_eq!(report.arrived, 3);
    stop_bridge.cancel();
    let (bridge_report, bridge_session) = within(Duration::from_secs(10), "the bridge", bridge).await??;
    let bridge_report = bridge_report?;
    assert_eq!(bridge_report.goals, 1, "{bridge_report:?}");
    assert!(bridge_report.paths >= 4 && bridge_report.marker_arrays > 0, "{bridge_report:?}");
    coordinator.stop().await?;
    for s in [bridge_session, ros] {
        s.close().await.z()?;
    }
    ntm_tests::close_all(sessions).await?;
    fabric.close().await
}
