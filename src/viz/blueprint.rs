//! The recording's default layout (a Rerun blueprint), written into the `.rrd` itself.
//!
//! ```text
//! ┌──────────────────────────────────────────────┐
//! │ [ego view] [world view] [about]   (tabs)     │  3D: origin world/radar, the eye behind
//! │                                              │      and above the radar, looking ahead
//! │                                              │
//! ├──────────────────────────────────────────────┤
//! │ per frame: points, moving, clusters, tracks, │  one time-series view
//! │            TP, FP, FN, IDS                   │
//! └──────────────────────────────────────────────┘
//! ```
//!
//! The SDK's `rerun::blueprint` builder cannot set a 3D view's eye (its view properties are
//! crate-private) and gives every view a random id; the blueprint is therefore written here
//! archetype by archetype, as that builder does, with fixed ids, so that one input gives one
//! layout. It is sent as the recording's *default* blueprint: a user's own layout (the viewer
//! remembers it) wins until "reset blueprint".

use rerun::external::re_log_types::{BlueprintActivationCommand, LogMsg};
use rerun::external::re_sdk_types::blueprint::archetypes::{
    ContainerBlueprint, EyeControls3D, PanelBlueprint, TimePanelBlueprint, ViewBlueprint,
    ViewContents, ViewportBlueprint,
};
use rerun::external::re_sdk_types::blueprint::components::{
    ActiveTab, ContainerKind, Eye3DKind, IncludedContent, PanelState, QueryExpression,
    RootContainer, RowShare, TimelineName, ViewClass,
};
use rerun::{RecordingStream, RecordingStreamError};

use super::paths;

/// One view of the layout.
struct ViewSpec {
    id: u128,
    class: &'static str,
    name: &'static str,
    origin: &'static str,
    contents: Vec<String>,
}

impl ViewSpec {
    fn path(&self) -> String {
        format!("view/{}", uuid_text(self.id))
    }
}

/// The 8-4-4-4-12 form of a UUID.
fn uuid_text(id: u128) -> String {
    let h = format!("{id:032x}");
    format!(
        "{}-{}-{}-{}-{}",
        &h[0..8],
        &h[8..12],
        &h[12..16],
        &h[16..20],
        &h[20..32]
    )
}

fn uuid(id: u128) -> rerun::datatypes::Uuid {
    rerun::datatypes::Uuid {
        bytes: id.to_be_bytes(),
    }
}

// Fixed ids (version-4 layout, so the viewer treats them as ordinary UUIDs).
const ROOT: u128 = 0x5a7e_0c4b_0001_4000_8000_0000_0000_0001;
const TABS: u128 = 0x5a7e_0c4b_0001_4000_8000_0000_0000_0002;
const EGO_VIEW: u128 = 0x5a7e_0c4b_0001_4000_8000_0000_0000_0010;
const WORLD_VIEW: u128 = 0x5a7e_0c4b_0001_4000_8000_0000_0000_0011;
const ABOUT_VIEW: u128 = 0x5a7e_0c4b_0001_4000_8000_0000_0000_0012;
const SERIES_VIEW: u128 = 0x5a7e_0c4b_0001_4000_8000_0000_0000_0013;

/// The names of the layout's views (checked by tests/replay_rrd.rs).
pub const EGO_VIEW_NAME: &str = "ego view";
pub const WORLD_VIEW_NAME: &str = "world view";
pub const SERIES_VIEW_NAME: &str = "per frame";
pub const ABOUT_VIEW_NAME: &str = "about this recording";

/// Where the ego view's eye sits, in the radar frame (x forward, z up): 12 m behind and 16 m
/// above the radar, looking at a point 18 m ahead on the ground plane (VoD's objects are
/// labelled up to 50 m, most within 25 m).
pub const EYE_POSITION: [f32; 3] = [-12.0, 0.0, 16.0];
pub const EYE_TARGET: [f32; 3] = [18.0, 0.0, 0.0];

fn views() -> [ViewSpec; 4] {
    let all = |excl: &[&str]| {
        let mut v = vec!["/**".to_string()];
        v.extend(excl.iter().map(|e| format!("- /{e}/**")));
        v
    };
    [
        ViewSpec {
            id: EGO_VIEW,
            class: "3D",
            name: EGO_VIEW_NAME,
            origin: paths::RADAR,
            contents: all(&[paths::METRICS, paths::DESCRIPTION]),
        },
        ViewSpec {
            id: WORLD_VIEW,
            class: "3D",
            name: WORLD_VIEW_NAME,
            origin: paths::WORLD,
            contents: all(&[paths::METRICS, paths::DESCRIPTION]),
        },
        ViewSpec {
            id: ABOUT_VIEW,
            class: "TextDocument",
            name: ABOUT_VIEW_NAME,
            origin: paths::DESCRIPTION,
            contents: vec!["$origin".to_string()],
        },
        ViewSpec {
            id: SERIES_VIEW,
            class: "TimeSeries",
            name: SERIES_VIEW_NAME,
            origin: paths::METRICS,
            contents: vec!["$origin/**".to_string()],
        },
    ]
}

/// The blueprint's messages, for a recording of application `app`.
fn messages(app: &'static str, recording_id: &str) -> Result<Vec<LogMsg>, RecordingStreamError> {
    let (bp, storage) = rerun::RecordingStreamBuilder::new(app)
        .recording_id(format!("{recording_id}-blueprint"))
        .blueprint()
        .memory()?;
    // The viewer identifies blueprint data by this timeline.
    bp.set_time_sequence("blueprint", 0);
    let views = views();
    for v in &views {
        bp.log(
            format!("{}/ViewContents", v.path()),
            &ViewContents::new(
                v.contents
                    .iter()
                    .map(|q| QueryExpression(q.as_str().into())),
            ),
        )?;
        bp.log(
            v.path(),
            &ViewBlueprint::new(ViewClass(v.class.into()))
                .with_display_name(v.name)
                .with_space_origin(v.origin),
        )?;
    }
    // The ego view's eye: behind and above the radar, looking forward; it stays there in the
    // radar frame while the world moves past.
    bp.log(
        format!("{}/EyeControls3D", views[0].path()),
        &EyeControls3D::new()
            .with_kind(Eye3DKind::Orbital)
            .with_position(EYE_POSITION)
            .with_look_target(EYE_TARGET)
            .with_eye_up([0.0f32, 0.0, 1.0]),
    )?;
    let content = |p: String| IncludedContent(p.as_str().into());
    let tabs_path = format!("container/{}", uuid_text(TABS));
    bp.log(
        tabs_path.as_str(),
        &ContainerBlueprint::new(ContainerKind::Tabs)
            .with_contents([
                content(views[0].path()),
                content(views[1].path()),
                content(views[2].path()),
            ])
            .with_active_tab(ActiveTab(views[0].path().as_str().into())),
    )?;
    bp.log(
        format!("container/{}", uuid_text(ROOT)),
        &ContainerBlueprint::new(ContainerKind::Vertical)
            .with_contents([content(tabs_path.clone()), content(views[3].path())])
            .with_row_shares([RowShare(3.0.into()), RowShare(1.0.into())]),
    )?;
    bp.log(
        "viewport",
        &ViewportBlueprint::new()
            .with_root_container(RootContainer(uuid(ROOT)))
            .with_auto_layout(false)
            .with_auto_views(false),
    )?;
    bp.log(
        "blueprint_panel",
        &PanelBlueprint::new().with_state(PanelState::Collapsed),
    )?;
    bp.log(
        "selection_panel",
        &PanelBlueprint::new().with_state(PanelState::Collapsed),
    )?;
    bp.log(
        "time_panel",
        // Collapsed: the play controls and the scrubber, not the stream tree (a quarter of
        // the window otherwise).
        &TimePanelBlueprint::new()
            .with_state(PanelState::Collapsed)
            .with_timeline(TimelineName(paths::TIMELINE_FRAME.into())),
    )?;
    // As the SDK's own builder does: the storage flushes its stream on `take`.
    Ok(storage.take())
}

/// Send the layout into `rec` as its default blueprint.
pub fn send_default(
    rec: &RecordingStream,
    app: &'static str,
    recording_id: &str,
) -> Result<(), RecordingStreamError> {
    let msgs = messages(app, recording_id)?;
    let Some(first) = msgs.first() else {
        return Ok(());
    };
    let cmd = BlueprintActivationCommand {
        blueprint_id: first.store_id().clone(),
        make_active: false,
        make_default: true,
    };
    rec.send_blueprint(msgs, cmd);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_uuid_shaped_and_distinct() {
        let ids: Vec<String> = views().iter().map(|v| v.path()).collect();
        assert_eq!(ids[0], "view/5a7e0c4b-0001-4000-8000-000000000010");
        let mut sorted = ids.clone();
        sorted.dedup();
        assert_eq!(sorted.len(), 4);
    }

    #[test]
    fn the_blueprint_is_written() {
        let msgs = messages("ratrack_replay", "test").unwrap();
        assert!(msgs.len() > 3, "{} messages", msgs.len());
    }
}
