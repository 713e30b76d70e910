//! Parameter protocol and parameter files against the sim.

mod common;

use std::path::Path;
use std::time::Duration;

use common::*;
use swarmsign::mav::dialect::MavParamType;
use swarmsign::mav::params::{self, ParamError};
use swarmsign::mav::Flavour;
use swarmsign::sim::SimConfig;

fn repo(p: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

#[tokio::test(start_paused = true)]
async fn read_set_verify_and_missing() {
    limited(async {
        let (sim, v) = connected(Flavour::Px4).await;
        let c = v.params();
        let p = c.read("COM_OF_LOSS_T").await.expect("read");
        assert_eq!(p.value, 1.0);
        assert_eq!(p.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
        // Integer parameter through PX4's bytewise encoding.
        let p = c.set("COM_OBL_RC_ACT", 4.0, None).await.expect("set int");
        assert_eq!(
            (p.value, p.param_type),
            (4.0, MavParamType::MAV_PARAM_TYPE_INT32)
        );
        assert_eq!(sim.param("COM_OBL_RC_ACT").await, Some(4.0));
        c.set("COM_OF_LOSS_T", 0.25, None).await.expect("set float");
        assert_eq!(sim.param("COM_OF_LOSS_T").await, Some(0.25));
        // A parameter that does not exist: firmwares stay silent, we time out with a typed error.
        let mut quick = c.clone();
        quick.timeout = Duration::from_millis(150);
        quick.attempts = 2;
        match quick.read("NO_SUCH_PARAM").await {
            Err(ParamError::NoAnswer(n)) => assert_eq!(n, "NO_SUCH_PARAM"),
            other => panic!("expected NoAnswer, got {other:?}"),
        }
        assert!(matches!(
            c.read("THIS_NAME_IS_TOO_LONG").await,
            Err(ParamError::BadName(_))
        ));
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn ardupilot_int_params_use_c_cast() {
    limited(async {
        let (sim, v) = connected(Flavour::ArduPilot).await;
        let p = v
            .params()
            .set("FENCE_ACTION", 2.0, None)
            .await
            .expect("set");
        assert_eq!(
            (p.value, p.param_type),
            (2.0, MavParamType::MAV_PARAM_TYPE_INT8)
        );
        assert_eq!(sim.param("FENCE_ACTION").await, Some(2.0));
    })
    .await
}

async fn check_then_apply(flavour: Flavour, file: &str) {
    let (sim, v) = connected(flavour).await;
    let entries = params::load_file(&repo(file)).expect("file parses");
    assert!(entries.len() >= 4, "{file} has {} entries", entries.len());
    let c = v.params();
    let before = params::check(&c, &entries).await.expect("check");
    assert!(!before.is_empty(), "defaults differ from the file");
    assert!(
        before.iter().all(|m| m.actual.is_some()),
        "sim has every parameter: {before:?}"
    );
    let report = params::apply(&c, &entries).await.expect("apply");
    assert_eq!(report.changed.len(), before.len());
    assert_eq!(report.changed.len() + report.unchanged.len(), entries.len());
    assert!(params::check(&c, &entries).await.expect("check").is_empty());
    // The autopilot stores REAL32 (1.8 reads back as 1.7999999523): compare at that precision.
    for e in &entries {
        let stored = sim.param(&e.name).await.map(|v| v as f32);
        assert_eq!(stored, Some(e.value as f32), "{}", e.name);
    }
}

#[tokio::test(start_paused = true)]
async fn px4_offboard_file_checks_and_applies() {
    limited(check_then_apply(
        Flavour::Px4,
        "firmware_params/px4_offboard.params",
    ))
    .await
}

#[tokio::test(start_paused = true)]
async fn ardupilot_guided_file_checks_and_applies() {
    limited(check_then_apply(
        Flavour::ArduPilot,
        "firmware_params/ardupilot_guided.parm",
    ))
    .await
}

#[tokio::test(start_paused = true)]
async fn px4_mocap_file_checks_and_applies() {
    limited(check_then_apply(
        Flavour::Px4,
        "firmware_params/px4_mocap.params",
    ))
    .await
}

#[tokio::test(start_paused = true)]
async fn ardupilot_mocap_file_checks_and_applies() {
    limited(check_then_apply(
        Flavour::ArduPilot,
        "firmware_params/ardupilot_mocap.parm",
    ))
    .await
}

#[tokio::test(start_paused = true)]
async fn apply_refuses_a_file_with_missing_parameters_and_sets_nothing() {
    limited(async {
        let (sim, v) = sim_and_vehicle(SimConfig::new(Flavour::Px4)).await;
        let entries = params::parse_file_text(
            "t.params",
            "1\t1\tCOM_OF_LOSS_T\t0.3\t9\n1\t1\tNOT_ON_THIS_FW\t1\t6\n",
        )
        .unwrap();
        let mut c = v.params();
        c.timeout = Duration::from_millis(150);
        c.attempts = 2;
        match params::apply(&c, &entries).await {
            Err(ParamError::Missing(m)) => assert_eq!(m, vec!["NOT_ON_THIS_FW".to_string()]),
            other => panic!("expected Missing, got {other:?}"),
        }
        assert_eq!(
            sim.param("COM_OF_LOSS_T").await,
            Some(1.0),
            "nothing applied"
        );
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn apply_reports_a_partial_application() {
    limited(async {
        let (sim, v) = connected(Flavour::Px4).await;
        // Wrong type in the file: PX4 decodes with the parameter's own type (REAL32), so the
        // INT32-encoded value reads back differently and verification fails for that line only.
        let entries = params::parse_file_text(
            "t.params",
            "1\t1\tCOM_OBL_RC_ACT\t4\t6\n1\t1\tMIS_TAKEOFF_ALT\t3\t6\n",
        )
        .unwrap();
        match params::apply(&v.params(), &entries).await {
            Err(ParamError::PartlyApplied { applied, failed }) => {
                assert_eq!(applied, vec!["COM_OBL_RC_ACT".to_string()]);
                assert_eq!(failed.len(), 1);
                assert_eq!(failed[0].0, "MIS_TAKEOFF_ALT");
            }
            other => panic!("expected PartlyApplied, got {other:?}"),
        }
        assert_eq!(sim.param("COM_OBL_RC_ACT").await, Some(4.0));
    })
    .await
}
