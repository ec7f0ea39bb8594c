//! Mesh primitives: closed and consistently wound, exact polygonal volumes, bounds, errors.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;

use geomvla_recorder::sim::raster::{Mesh, MeshError};
use nalgebra::{Point3, Vector3};

/// Volume by the divergence theorem; positive only if every face is wound outward.
fn volume(mesh: &Mesh) -> f64 {
    let p = mesh.positions();
    mesh.triangles()
        .iter()
        .map(|&[a, b, c]| {
            let (a, b, c) = (
                p[a as usize].coords,
                p[b as usize].coords,
                p[c as usize].coords,
            );
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

/// Every directed edge appears once and its reverse once: closed, manifold, consistent.
fn assert_closed_and_consistent(mesh: &Mesh, name: &str) {
    let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
    for &[a, b, c] in mesh.triangles() {
        for e in [(a, b), (b, c), (c, a)] {
            *edges.entry(e).or_default() += 1;
        }
    }
    for (&(a, b), &n) in &edges {
        assert_eq!(n, 1, "{name}: edge {a}->{b} used {n} times");
        assert_eq!(
            edges.get(&(b, a)),
            Some(&1),
            "{name}: edge {a}->{b} has no twin"
        );
    }
}

fn polygon_area(r: f64, n: u32) -> f64 {
    0.5 * n as f64 * r * r * (std::f64::consts::TAU / n as f64).sin()
}

#[test]
fn primitives_are_closed_outward_solids_with_exact_volumes() {
    let n = 32;
    let cuboid = Mesh::cuboid(Vector3::new(0.1, 0.2, 0.3)).unwrap();
    let cylinder = Mesh::cylinder(0.05, 0.1, n).unwrap();
    let cup = Mesh::cup(0.04, 0.1, 0.005, n).unwrap();
    let sphere = Mesh::sphere(0.05, n).unwrap();
    let capsule = Mesh::capsule(0.02, 0.08, n).unwrap();
    for (mesh, name) in [
        (&cuboid, "cuboid"),
        (&cylinder, "cylinder"),
        (&cup, "cup"),
        (&sphere, "sphere"),
        (&capsule, "capsule"),
    ] {
        assert_closed_and_consistent(mesh, name);
        // Stored normals are unit and agree with the winding.
        let p = mesh.positions();
        for (&[a, b, c], nrm) in mesh.triangles().iter().zip(mesh.face_normals()) {
            let cross = (p[b as usize] - p[a as usize]).cross(&(p[c as usize] - p[a as usize]));
            assert!(
                (nrm.norm() - 1.0).abs() < 1e-12 && cross.dot(nrm) > 0.0,
                "{name}"
            );
        }
    }
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12 * b.abs().max(1e-9);
    assert!(close(volume(&cuboid), 0.2 * 0.4 * 0.6));
    assert!(close(volume(&cylinder), polygon_area(0.05, n) * 0.2));
    // Cup: outer prism minus the cavity (radius 0.035 from z = 0.005 to the rim).
    let cup_volume = polygon_area(0.04, n) * 0.1 - polygon_area(0.035, n) * 0.095;
    assert!(close(volume(&cup), cup_volume));
    let ball = 4.0 / 3.0 * std::f64::consts::PI * 0.05f64.powi(3);
    assert!((volume(&sphere) - ball).abs() < 0.03 * ball);
    let pill = std::f64::consts::PI * 0.02f64.powi(2) * (0.16 + 4.0 / 3.0 * 0.02);
    assert!((volume(&capsule) - pill).abs() < 0.05 * pill);
}

#[test]
fn cup_sits_on_its_origin_and_opens_upward() {
    let cup = Mesh::cup(0.04, 0.1, 0.005, 24).unwrap();
    let b = cup.bounds();
    assert!((b.min - Point3::new(-0.04, -0.04, 0.0)).norm() < 1e-3);
    assert!((b.max.z - 0.1).abs() < 1e-12 && (b.max.x - 0.04).abs() < 1e-12);
    // The floor of the cavity faces up at z = wall; the rim faces up at z = height.
    let p = cup.positions();
    let up_at = |z: f64| {
        cup.triangles()
            .iter()
            .zip(cup.face_normals())
            .any(|(&[a, _, _], n)| {
                (p[a as usize].z - z).abs() < 1e-12 && (n - Vector3::z()).norm() < 1e-12
            })
    };
    assert!(up_at(0.005) && up_at(0.1));
}

#[test]
fn bounds_contain_every_vertex() {
    let mesh = Mesh::capsule(0.03, 0.1, 16).unwrap();
    let b = mesh.bounds();
    for p in mesh.positions() {
        assert!((p - b.center).norm() <= b.radius + 1e-12);
        assert!((0..3).all(|i| p[i] >= b.min[i] && p[i] <= b.max[i]));
    }
    assert!((b.max.z - 0.13).abs() < 1e-12 && (b.min.z + 0.13).abs() < 1e-12);
}

#[test]
fn bad_dimensions_are_errors_naming_the_value() {
    let err = Mesh::cylinder(-0.1, 0.1, 16).unwrap_err();
    assert!(err.to_string().contains("radius") && err.to_string().contains("-0.1"));
    assert!(matches!(
        Mesh::cup(0.04, 0.1, 0.04, 16),
        Err(MeshError::CupWallTooThick { .. })
    ));
    assert!(matches!(
        Mesh::sphere(0.1, 2),
        Err(MeshError::TooFewSegments { .. })
    ));
    assert!(Mesh::cuboid(Vector3::new(0.1, f64::NAN, 0.1)).is_err());
    assert!(matches!(
        Mesh::new(vec![Point3::origin()], vec![[0, 0, 1]]),
        Err(MeshError::BadIndex { index: 1, .. })
    ));
    assert_eq!(Mesh::new(vec![], vec![]), Err(MeshError::Empty));
}
