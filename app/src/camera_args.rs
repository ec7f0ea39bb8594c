//! `--camera` of `geomvla record` and `geomvla run` on a real rig: `NAME=DEVICE` for a colour
//! node (a webcam; its depth is invalid), or `NAME=color:DEVICE,depth:DEVICE` for an RGB-D
//! camera whose depth arrives on its own node (a RealSense over UVC), paired by capture time
//! and registered to colour with the station's `depth_sensor` calibration.

use anyhow::{Context, Result, bail};
use geomvla_recorder::clock::Clock;
use geomvla_recorder::devices::cameras::registration::DepthRegistration;
use geomvla_recorder::devices::cameras::{Camera, RgbdPair, V4l2Camera};
use geomvla_recorder::station::StationConfig;

/// One parsed `--camera` value.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraArg {
    /// The station camera it feeds.
    pub name: String,
    /// Its colour node.
    pub color: String,
    /// Its depth node, if it has one of its own.
    pub depth: Option<String>,
}

/// Parses `NAME=DEVICE` or `NAME=color:DEVICE,depth:DEVICE` (either order).
pub fn parse(arg: &str) -> Result<CameraArg> {
    let usage = "expected NAME=DEVICE (e.g. front=/dev/video0) or \
                 NAME=color:DEVICE,depth:DEVICE (e.g. wrist=color:/dev/video4,depth:/dev/video2)";
    let (name, nodes) = arg
        .split_once('=')
        .with_context(|| format!("--camera `{arg}`: {usage}"))?;
    if name.is_empty() || nodes.is_empty() {
        bail!("--camera `{arg}`: {usage}");
    }
    if !nodes.contains("color:") && !nodes.contains("depth:") {
        return Ok(CameraArg {
            name: name.into(),
            color: nodes.into(),
            depth: None,
        });
    }
    let (mut color, mut depth) = (None, None);
    for part in nodes.split(',') {
        let slot = match part.split_once(':') {
            Some(("color", dev)) => (&mut color, dev),
            Some(("depth", dev)) => (&mut depth, dev),
            _ => bail!("--camera `{arg}`: `{part}` is neither color:DEVICE nor depth:DEVICE"),
        };
        if slot.1.is_empty() || slot.0.replace(slot.1.to_string()).is_some() {
            bail!("--camera `{arg}`: give each of color: and depth: once, with a device");
        }
    }
    Ok(CameraArg {
        name: name.into(),
        color: color.with_context(|| format!("--camera `{arg}`: no color:DEVICE"))?,
        depth,
    })
}

/// Opens the cameras `args` name on `station`, stamping frames on `clock`. A depth node needs
/// the station camera's `depth_sensor` (unit, intrinsics, `T_color_depth`).
pub fn open(
    args: &[String],
    station: &StationConfig,
    clock: Clock,
) -> Result<Vec<Box<dyn Camera>>> {
    let parsed = args.iter().map(|a| parse(a)).collect::<Result<Vec<_>>>()?;
    for (i, p) in parsed.iter().enumerate() {
        if parsed[..i].iter().any(|q| q.name == p.name) {
            bail!("--camera: camera `{}` is given twice", p.name);
        }
    }
    // Every camera's station entry and depth calibration is checked before any device is
    // opened.
    let mut plans = Vec::with_capacity(parsed.len());
    for (a, arg) in args.iter().zip(parsed) {
        let cam = station.camera(&arg.name).with_context(|| {
            format!(
                "--camera `{a}`: the station `{}` has no camera `{}`",
                station.origin, arg.name
            )
        })?;
        let depth = match &arg.depth {
            None => None,
            Some(node) => Some((
                node.clone(),
                cam.depth_sensor.with_context(|| {
                    format!(
                        "--camera `{a}`: camera `{}` of station `{}` has no \
                         [cameras.depth_sensor] (unit_m, its intrinsics, T_color_depth) to \
                         register its depth node with",
                        arg.name, station.origin
                    )
                })?,
            )),
        };
        plans.push((arg, cam, depth));
    }
    let fps = station.camera_hz;
    let mut cameras: Vec<Box<dyn Camera>> = Vec::new();
    for (arg, cam, depth) in plans {
        let color = V4l2Camera::open(&arg.color, &arg.name, cam.intrinsics, fps, clock)?;
        let Some((node, sensor)) = depth else {
            cameras.push(Box::new(color));
            continue;
        };
        let depth = V4l2Camera::open_depth(
            &node,
            &arg.name,
            sensor.intrinsics,
            sensor.unit_m,
            fps,
            clock,
        )?;
        let registration = DepthRegistration {
            depth: sensor.intrinsics,
            color: cam.intrinsics,
            t_color_depth: sensor.t_color_depth,
        };
        cameras.push(Box::new(RgbdPair::new(
            Box::new(color),
            Box::new(depth),
            registration,
            fps,
        )?));
    }
    Ok(cameras)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arg(name: &str, color: &str, depth: Option<&str>) -> CameraArg {
        CameraArg {
            name: name.into(),
            color: color.into(),
            depth: depth.map(str::to_string),
        }
    }

    #[test]
    fn colour_only_and_two_node_cameras_parse() {
        assert_eq!(
            parse("front=/dev/video0").unwrap(),
            arg("front", "/dev/video0", None)
        );
        let two = arg("wrist", "/dev/video4", Some("/dev/video2"));
        assert_eq!(
            parse("wrist=color:/dev/video4,depth:/dev/video2").unwrap(),
            two
        );
        assert_eq!(
            parse("wrist=depth:/dev/video2,color:/dev/video4").unwrap(),
            two
        );
    }

    #[test]
    fn malformed_camera_arguments_say_what_is_expected() {
        for bad in [
            "front",
            "=/dev/video0",
            "wrist=depth:/dev/video2",
            "wrist=color:/dev/video4,ir:/dev/video3",
            "wrist=color:/dev/video4,color:/dev/video5",
            "wrist=color:,depth:/dev/video2",
        ] {
            let e = parse(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--camera `{bad}`")), "{e}");
        }
    }

    #[test]
    fn a_depth_node_without_a_depth_sensor_or_an_unknown_camera_is_refused() {
        let sim = StationConfig::builtin_sim().unwrap();
        let e = open(&["top=/dev/video0".into()], &sim, Clock::new())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("has no camera `top`"), "{e}");
        // The simulated station's cameras deliver registered depth: no depth_sensor, and the
        // error says what to add before any device is touched.
        let two_nodes = "wrist=color:/dev/video-none,depth:/dev/video-none2".to_string();
        let e = open(std::slice::from_ref(&two_nodes), &sim, Clock::new())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("has no [cameras.depth_sensor]"), "{e}");
        // Also when another camera comes first: nothing is opened before every camera checks.
        let e = open(
            &["front=/dev/video-none".into(), two_nodes.clone()],
            &sim,
            Clock::new(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("has no [cameras.depth_sensor]"), "{e}");
        // On the real station the calibration is there; the missing device is reported.
        let real = StationConfig::from_toml_str(
            geomvla_assets::ALOHA2_REAL_STATION,
            "aloha2_real.toml",
            None,
        )
        .unwrap();
        let e = open(&[two_nodes], &real, Clock::new())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("/dev/video-none") && e.contains("cannot open"),
            "{e}"
        );
        let e = open(
            &[
                "front=/dev/video-none".into(),
                "front=/dev/video-none".into(),
            ],
            &real,
            Clock::new(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("camera `front` is given twice"), "{e}");
    }
}
