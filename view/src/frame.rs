//! One frame of the page: everything it draws, as JSON. The live viewer
//! sends one every 50 ms; a replay builds them in the page from the log.

use serde::Serialize;

/// A car on the map: its pose and command as the arena publishes them
/// (`x`, `y`, `yaw`, `v`, `steer`, `speed` in the JSON), and its trail.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CarView {
    pub car: String,
    #[serde(flatten)]
    pub pose: wire::json::CarPose,
    /// Recent positions, oldest first.
    pub trail: Vec<[f64; 2]>,
}

/// A leaderboard row.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BoardRow {
    pub pos: usize,
    pub car: String,
    pub laps: u32,
    pub last: Option<f64>,
    pub best: Option<f64>,
    /// To the leader: `-` for the leader, else metres (or laps) behind.
    pub gap: String,
    pub collisions: u32,
    /// racing, finished or retired.
    pub state: String,
}

/// A line of the events ticker.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Ticker {
    pub time: f64,
    pub text: String,
}

/// The selected car's LiDAR, every beam or a decimation of them.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ScanView {
    pub car: String,
    pub angle_min: f64,
    pub angle_increment: f64,
    pub ranges: Vec<f32>,
}

/// What the page shows at one moment.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Frame {
    pub race: Option<String>,
    pub track: Option<String>,
    /// What the viewer waits for, when it has nothing to show.
    pub waiting: Option<String>,
    /// Sim seconds.
    pub time: f64,
    pub rtf: f64,
    /// Changes when the map does (the page then fetches `/map.json`).
    pub map_version: u64,
    /// The races the viewer sees.
    pub races: Vec<String>,
    pub cars: Vec<CarView>,
    pub board: Vec<BoardRow>,
    /// The latest events, oldest first.
    pub events: Vec<Ticker>,
    pub scan: Option<ScanView>,
}

/// A map for the page: the PNG and where it lies.
#[derive(Debug, Clone, Serialize)]
pub struct MapView {
    pub version: u64,
    pub track: String,
    pub width: usize,
    pub height: usize,
    pub resolution: f64,
    pub origin: [f64; 3],
    /// The world box `[x0, y0, x1, y1]` of the free cells, 1 m around: the
    /// page fits it to its canvas.
    pub bounds: [f64; 4],
    #[serde(skip)]
    pub png: Vec<u8>,
}

impl MapView {
    /// A map from its PNG (0 wall, 255 free, top row first).
    pub fn from_png(
        version: u64,
        track: &str,
        png: Vec<u8>,
        resolution: f64,
        origin: [f64; 3],
    ) -> anyhow::Result<Self> {
        let img = image::load_from_memory(&png)?.into_luma8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let (mut c0, mut c1, mut r0, mut r1) = (w, 0, h, 0);
        for (x, y, p) in img.enumerate_pixels() {
            if p.0[0] > 128 {
                let (x, y) = (x as usize, h - 1 - y as usize);
                c0 = c0.min(x);
                c1 = c1.max(x + 1);
                r0 = r0.min(y);
                r1 = r1.max(y + 1);
            }
        }
        if c0 >= c1 {
            (c0, c1, r0, r1) = (0, w, 0, h);
        }
        let at = |c: usize, r: usize| {
            (
                origin[0] + c as f64 * resolution,
                origin[1] + r as f64 * resolution,
            )
        };
        let ((x0, y0), (x1, y1)) = (at(c0, r0), at(c1, r1));
        Ok(Self {
            version,
            track: track.to_string(),
            width: w,
            height: h,
            resolution,
            origin,
            bounds: [x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0],
            png,
        })
    }

    /// A map from a race log's `nav_msgs/OccupancyGrid` (100 wall, row 0 at the origin).
    pub fn from_grid(version: u64, track: &str, g: &wire::OccupancyGrid) -> anyhow::Result<Self> {
        let (w, h) = (g.width as usize, g.height as usize);
        anyhow::ensure!(
            g.data.len() == w * h,
            "the map's data is not width x height"
        );
        let img = image::GrayImage::from_fn(w as u32, h as u32, |x, y| {
            let v = g.data[(h - 1 - y as usize) * w + x as usize];
            image::Luma([if v >= 50 { 0 } else { 255 }])
        });
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        let yaw = {
            let [x, y, z, w] = g.origin_orientation;
            (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
        };
        Self::from_png(
            version,
            track,
            png,
            g.resolution as f64,
            [g.origin_position[0], g.origin_position[1], yaw],
        )
    }
}

impl MapView {
    /// The map as a `nav_msgs/OccupancyGrid` (100 wall, 0 free, row 0 at
    /// the origin) in frame `map`.
    pub fn to_grid(&self) -> anyhow::Result<wire::OccupancyGrid> {
        let img = image::load_from_memory(&self.png)?.into_luma8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut data = vec![0i8; w * h];
        for (x, y, p) in img.enumerate_pixels() {
            if p.0[0] <= 128 {
                data[(h - 1 - y as usize) * w + x as usize] = 100;
            }
        }
        Ok(wire::OccupancyGrid {
            header: wire::Header {
                frame_id: "map".into(),
                ..Default::default()
            },
            resolution: self.resolution as f32,
            width: w as u32,
            height: h as u32,
            origin_position: [self.origin[0], self.origin[1], 0.0],
            origin_orientation: wire::Odometry::quaternion_from_yaw(self.origin[2]),
            data,
            ..Default::default()
        })
    }
}

/// The ticker's line for an event (None for those it does not show).
pub fn ticker_text(ev: &wire::json::RaceEvent) -> Option<String> {
    use wire::json::RaceEvent as E;
    Some(match ev {
        E::Start { cars, track, .. } => format!("start on {track}: {}", cars.join(", ")),
        E::Lap {
            car, lap, lap_time, ..
        } => format!("{car} lap {lap}: {lap_time:.2} s"),
        E::Collision { car, with, .. } if with == "wall" => format!("{car} hits the wall"),
        E::Collision { car, with, .. } => format!("{car} touches {with}"),
        E::Finish {
            car,
            position,
            total_time,
            ..
        } => {
            format!("{car} finishes P{position} in {total_time:.2} s")
        }
        E::Retire { car, reason, .. } => format!("{car} retires: {reason}"),
        E::WrongWay { car, distance, .. } => {
            format!("{car} is going the wrong way ({distance:.0} m backwards)")
        }
        E::End { reason, .. } => format!("race over: {reason}"),
    })
}
