//! Collision tests: a car's footprint (a length x width rectangle centred on
//! its pose) against the wall cells of the map and against other cars, with
//! parry2d's exact convex intersection tests.

use crate::map::OccupancyMap;
use parry2d_f64::math::{Isometry, Vector};
use parry2d_f64::query;
use parry2d_f64::shape::Cuboid;

/// A car's footprint at a pose.
#[derive(Debug, Clone, Copy)]
pub struct Footprint {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub length: f64,
    pub width: f64,
}

impl Footprint {
    pub fn shape(&self) -> Cuboid {
        Cuboid::new(Vector::new(self.length / 2.0, self.width / 2.0))
    }
    pub fn isometry(&self) -> Isometry<f64> {
        Isometry::new(Vector::new(self.x, self.y), self.yaw)
    }
    /// Radius of the circle around the pose that holds the footprint.
    pub fn radius(&self) -> f64 {
        0.5 * self.length.hypot(self.width)
    }
}

/// Whether the footprint overlaps a wall cell (or leaves the map).
pub fn footprint_hits_wall(
    map: &OccupancyMap,
    x: f64,
    y: f64,
    yaw: f64,
    length: f64,
    width: f64,
) -> bool {
    let fp = Footprint {
        x,
        y,
        yaw,
        length,
        width,
    };
    let res = map.info.resolution;
    // Far from every wall: the clearance of the centre's cell bounds the
    // distance of any wall cell from the footprint.
    if map.clearance(x, y) > fp.radius() + 1.5 * res {
        return false;
    }
    let shape = fp.shape();
    let iso = fp.isometry();
    let cell = Cuboid::new(Vector::new(res / 2.0, res / 2.0));
    let (cx, cy) = map.world_to_cell(x, y);
    let reach = (fp.radius() / res).ceil() as i64 + 1;
    let (ccx, ccy) = (cx.floor() as i64, cy.floor() as i64);
    let origin_yaw = map.info.origin[2];
    for row in ccy - reach..=ccy + reach {
        for col in ccx - reach..=ccx + reach {
            if !map.is_wall(col, row) {
                continue;
            }
            let (wx, wy) = map.cell_to_world(col as f64 + 0.5, row as f64 + 0.5);
            // Quick reject on the bounding circles.
            if (wx - x).hypot(wy - y) > fp.radius() + res * std::f64::consts::FRAC_1_SQRT_2 {
                continue;
            }
            let cell_iso = Isometry::new(Vector::new(wx, wy), origin_yaw);
            if query::intersection_test(&iso, &shape, &cell_iso, &cell).unwrap_or(true) {
                return true;
            }
        }
    }
    false
}

/// Whether two car footprints overlap.
pub fn footprints_overlap(a: &Footprint, b: &Footprint) -> bool {
    if (a.x - b.x).hypot(a.y - b.y) > a.radius() + b.radius() {
        return false;
    }
    query::intersection_test(&a.isometry(), &a.shape(), &b.isometry(), &b.shape()).unwrap_or(true)
}
