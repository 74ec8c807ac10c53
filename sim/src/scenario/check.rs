//! A scenario's check, field by field: each problem named by the field's
//! path (`follower[1].rho0`, `noise.psi_var`), and where a text said it.

use formation_vision::code::Code;
use formation_wire::msg::RobotId;

use formation_leader::ekf::ProcessNoise;

use super::Scenario;

/// A field's path and what is wrong with it.
type Problem = (String, String);

fn bad(field: &str, problem: &str) -> Result<(), Problem> {
    Err((field.to_string(), problem.to_string()))
}

impl Scenario {
    /// The first field that is out of its range, or of the others' reach.
    pub(super) fn validate(&self) -> Result<(), Problem> {
        self.check_time()?;
        self.check_followers()?;
        self.check_noise()?;
        self.check_filter()?;
        self.check_laws()?;
        self.check_robot()?;
        self.check_leader()?;
        Ok(())
    }

    /// The period, the duration and the leader's segments.
    fn check_time(&self) -> Result<(), Problem> {
        if self.tc <= 0.0 {
            return bad("tc", "must be > 0");
        }
        if self.d <= 0.0 {
            return bad("d", "must be > 0");
        }
        if self.duration <= 0.0 {
            return bad("duration", "must be > 0");
        }
        if self.duration / self.tc > 1e8 {
            return bad("duration", "is more than 1e8 periods");
        }
        if self.substeps == 0 {
            return bad("substeps", "must be >= 1");
        }
        if self.leader.is_empty() {
            return bad("leader", "needs at least one segment");
        }
        if self.ticks() == 0 {
            return bad("duration", "is shorter than one period tc");
        }
        // Segments end on ticks: two that end within one period would be one.
        if self
            .leader
            .windows(2)
            .any(|w| self.tick_of(w[1].until) <= self.tick_of(w[0].until))
        {
            return bad(
                "leader.until",
                "must increase by at least one period tc from segment to segment",
            );
        }
        Ok(())
    }

    /// The followers: how many, their tree, their distances and limits.
    fn check_followers(&self) -> Result<(), Problem> {
        if self.follower.is_empty() {
            return bad("follower", "needs at least one follower");
        }
        if self.follower.len() >= RobotId::MAX as usize {
            return bad("follower", "has too many followers");
        }
        if let Err(e) = self.try_tree() {
            let child = match e {
                formation_wire::tree::TreeError::UnknownParent { child, .. }
                | formation_wire::tree::TreeError::Cycle(child) => child,
            };
            return bad(&format!("follower[{}].parent", child - 1), &e.to_string());
        }
        for (i, f) in self.follower.iter().enumerate() {
            if f.rho0 <= 0.0 {
                return bad(&format!("follower[{i}].rho0"), "must be > 0");
            }
            if f.rho_des <= 0.0 {
                return bad(&format!("follower[{i}].rho_des"), "must be > 0");
            }
            for (name, v) in [("v_max", f.v_max), ("w_max", f.w_max)] {
                if v.is_some_and(|v| v <= 0.0) {
                    return bad(&format!("follower[{i}].{name}"), "must be > 0");
                }
            }
        }
        Ok(())
    }

    /// The bearings' noise, the slip and the control's gains.
    fn check_noise(&self) -> Result<(), Problem> {
        let n = self.noise;
        for (f, v) in [
            ("noise.psi_var", n.psi_var),
            ("noise.xi_var", n.xi_var),
            ("noise.eta_var", n.eta_var),
        ] {
            // A bearing noise beyond 100 rad^2 means nothing (and squares overflow).
            if !(0.0..=100.0).contains(&v) {
                return bad(f, "must be in [0, 100] rad^2");
            }
        }
        for (f, v) in [
            ("slip.sigma_v", self.slip.sigma_v),
            ("slip.sigma_w", self.slip.sigma_w),
        ] {
            if !(0.0..=1e3).contains(&v) {
                return bad(f, "must be in [0, 1000]");
            }
        }
        if self.control.k1 <= 0.0 || self.control.k2 <= 0.0 {
            return bad("control", "gains k1, k2 must be > 0");
        }
        if self.control.rho_min <= 0.0 {
            return bad("control.rho_min", "must be > 0");
        }
        if !(0.0..=1e3).contains(&self.control.frame_tau) {
            return bad("control.frame_tau", "must be in [0, 1000] s");
        }
        Ok(())
    }

    /// The filter's parameters.
    fn check_filter(&self) -> Result<(), Problem> {
        let e = &self.ekf;
        if e.rho_scale <= 0.0 {
            return bad("ekf.rho_scale", "must be > 0");
        }
        if e.p0.iter().any(|v| *v <= 0.0) {
            return bad("ekf.p0", "must be > 0");
        }
        if e.r.iter().any(|v| *v <= 0.0) {
            return bad("ekf.r", "must be > 0");
        }
        if e.rho_floor <= 0.0 {
            return bad("ekf.rho_floor", "must be > 0");
        }
        match e.process {
            ProcessNoise::Diagonal { q } if q.iter().any(|v| *v < 0.0) => {
                return bad("ekf.process.q", "must be >= 0");
            }
            ProcessNoise::Slip { sigma_v, sigma_w } if sigma_v < 0.0 || sigma_w < 0.0 => {
                return bad("ekf.process", "sigmas must be >= 0");
            }
            _ => {}
        }
        Ok(())
    }

    /// The active law, the view barrier, the Gramian planner and the switching threshold.
    fn check_laws(&self) -> Result<(), Problem> {
        if self.active.period <= 0.0 {
            return bad("active.period", "must be > 0");
        }
        if !(self.control.view_margin >= 0.0 && self.control.view_margin.is_finite()) {
            return bad("control.view_margin", "must be >= 0");
        }
        if !(self.control.view_gain > 0.0 && self.control.view_gain.is_finite()) {
            return bad("control.view_gain", "must be > 0");
        }
        let g = &self.gramian;
        if !(g.bound > 0.0 && g.bound.is_finite()) {
            return bad("gramian.bound", "must be > 0");
        }
        if !(g.c_max >= 0.0 && g.c_max.is_finite()) {
            return bad("gramian.c_max", "must be >= 0");
        }
        if !(g.target_sigma > 0.0 && g.target_sigma.is_finite()) {
            return bad("gramian.target_sigma", "must be > 0");
        }
        if !(g.horizon >= self.tc && g.horizon.is_finite()) {
            return bad("gramian.horizon", "must be at least one period tc");
        }
        if g.levels == 0 {
            return bad("gramian.levels", "must be >= 1");
        }
        if g.replan_ticks == 0 {
            return bad("gramian.replan_ticks", "must be >= 1");
        }
        if self.switching.threshold <= 0.0 {
            return bad("switching.threshold", "must be > 0");
        }
        Ok(())
    }

    /// The robots' bodies, cameras and safety filter.
    fn check_robot(&self) -> Result<(), Problem> {
        if self.robot.timeout_ticks == 0 {
            return bad("robot.timeout_ticks", "must be >= 1");
        }
        if self.robot.v_max <= 0.0 {
            return bad("robot.v_max", "must be > 0");
        }
        if self.robot.w_max <= 0.0 {
            return bad("robot.w_max", "must be > 0");
        }
        if self.robot.occludes && self.robot.radius.is_none() {
            return bad(
                "robot.occludes",
                "needs robot.radius: a body that hides needs a size",
            );
        }
        let mut named = std::collections::BTreeSet::new();
        for (i, c) in self.camera.iter().enumerate() {
            if !(c.fov_deg > 0.0 && c.fov_deg <= 360.0) {
                return bad(&format!("camera[{i}].fov_deg"), "must be in (0, 360]");
            }
            if c.robot.is_some_and(|r| r as usize > self.follower.len()) {
                return bad(
                    &format!("camera[{i}].robot"),
                    &format!("is no robot: the robots are 0 to {}", self.follower.len()),
                );
            }
            if !named.insert(c.robot) {
                return bad(
                    &format!("camera[{i}].robot"),
                    "is given a camera twice (or two entries have no robot)",
                );
            }
        }
        if self.robot.radius.is_some_and(|r| r <= 0.0) {
            return bad("robot.radius", "must be > 0");
        }
        if self.robot.proximity_radius.is_some_and(|r| r <= 0.0) {
            return bad("robot.proximity_radius", "must be > 0");
        }
        if self.robot.proximity_sigma < 0.0 {
            return bad("robot.proximity_sigma", "must be >= 0");
        }
        if let Some(vision) = &self.vision {
            let Some(radius) = self.robot.radius else {
                return bad("vision", "needs robot.radius: a body to draw needs a size");
            };
            vision
                .check(radius, self.d)
                .map_err(|(field, problem)| (format!("vision.{field}"), problem))?;
            if self.rendered().is_some() {
                let robots = self.follower.len() + 1;
                if robots > Code::COUNT {
                    return bad(
                        "vision.mode",
                        &format!(
                            "rendered cameras tell {} robots apart by their colours, not {robots}",
                            Code::COUNT
                        ),
                    );
                }
                if let Some(i) = self.camera.iter().position(|c| c.fov_deg < 360.0) {
                    return bad(
                        &format!("camera[{i}].fov_deg"),
                        "a rendered camera is panoramic ([vision] gives its field): 360 or no [[camera]]",
                    );
                }
            }
        }
        for (field, x) in [
            ("safety.lookahead", self.safety.lookahead),
            ("safety.gamma", self.safety.gamma),
            ("safety.age_periods", self.safety.age_periods),
            ("safety.rejoin_gain", self.safety.rejoin_gain),
            ("safety.rejoin_speed", self.safety.rejoin_speed),
            ("safety.rejoin_influence", self.safety.rejoin_influence),
        ] {
            if x.is_nan() || x <= 0.0 {
                return bad(field, "must be > 0");
            }
        }
        Ok(())
    }

    /// The leader's path within its body's limits, and the link's delays.
    fn check_leader(&self) -> Result<(), Problem> {
        // The leader's path is the reference: its own body must be able to drive it.
        for (i, seg) in self.leader.iter().enumerate() {
            if seg.v.abs() > self.robot.v_max {
                return bad(&format!("leader[{i}].v"), "is beyond robot.v_max");
            }
            if seg.w.abs() > self.robot.w_max {
                return bad(&format!("leader[{i}].w"), "is beyond robot.w_max");
            }
        }
        for (f, v) in [
            ("link.command_delay", self.link.command_delay),
            ("link.eta_delay", self.link.eta_delay),
        ] {
            if !(0.0..=1000.0).contains(&v) {
                return bad(f, "must be in [0, 1000] periods");
            }
        }
        Ok(())
    }
}

/// "field `section.key` (line N)" for a byte offset into a TOML text: the key
/// of that line under the last table header above it.
pub(super) fn locate(text: &str, offset: usize) -> String {
    let offset = offset.min(text.len());
    let line_no = text[..offset].matches('\n').count() + 1;
    let line = text.lines().nth(line_no - 1).unwrap_or("");
    let key = line.split_once('=').map_or(line, |(k, _)| k).trim();
    let section = text[..offset]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_string());
    if key.is_empty() || key.starts_with('[') {
        return format!("line {line_no}");
    }
    match section {
        Some(sec) => format!("field `{sec}.{key}` (line {line_no})"),
        None => format!("field `{key}` (line {line_no})"),
    }
}

/// The dotted path of the first non-finite float in a TOML value.
pub(super) fn non_finite_field(v: &toml::Value, path: &str) -> Option<String> {
    let join = |k: &str| {
        if path.is_empty() {
            k.to_string()
        } else {
            format!("{path}.{k}")
        }
    };
    match v {
        toml::Value::Float(f) if !f.is_finite() => Some(path.to_string()),
        toml::Value::Table(t) => t.iter().find_map(|(k, v)| non_finite_field(v, &join(k))),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, v)| non_finite_field(v, &format!("{path}[{i}]"))),
        _ => None,
    }
}
