//! The URScript control program (`urscript/transam_control.script`), its parameters and
//! the register layout it shares with the driver.

/// The program template; `{{NAME}}` placeholders are filled by [`render`].
pub const TEMPLATE: &str = include_str!("../urscript/transam_control.script");
/// The first line of the program: how the emulator recognises it.
pub const PROGRAM_HEADER: &str = "def transam_control():";

/// `input_int_register_24`: 0 = stop, 1 = velocity.
pub const MODE_REGISTER: usize = 24;
/// `input_int_register_25`: command sequence number (also the watchdog variable).
pub const SEQUENCE_REGISTER: usize = 25;
/// `input_double_register_24..26`: vx, vy, vz (m/s).
pub const VELOCITY_REGISTER: usize = 24;
pub const MODE_STOP: i32 = 0;
pub const MODE_VELOCITY: i32 = 1;

/// Names of the input recipe the driver sets up, in order.
pub const INPUT_NAMES: [&str; 5] = [
    "input_int_register_24",
    "input_int_register_25",
    "input_double_register_24",
    "input_double_register_25",
    "input_double_register_26",
];

/// Tunables of the program.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptParams {
    /// Tip speed clamp (m/s).
    pub max_speed: f64,
    /// speedl/stopl acceleration (m/s²).
    pub accel: f64,
    /// A command older than this stops the arm (s).
    pub command_timeout: f64,
    /// RTDE watchdog: minimum update rate of the sequence register (Hz).
    pub watchdog_hz: f64,
}

/// The program text with the parameters filled in.
pub fn render(p: &ScriptParams) -> String {
    TEMPLATE
        .replace("{{MAX_SPEED}}", &format!("{:.6}", p.max_speed))
        .replace("{{ACCEL}}", &format!("{:.6}", p.accel))
        .replace("{{COMMAND_TIMEOUT}}", &format!("{:.6}", p.command_timeout))
        .replace("{{WATCHDOG_HZ}}", &format!("{:.6}", p.watchdog_hz))
}

/// Recognises the program and reads its parameters back (what the emulator runs).
pub fn parse(program: &str) -> Option<ScriptParams> {
    if program.lines().next().map(str::trim) != Some(PROGRAM_HEADER) {
        return None;
    }
    let global = |name: &str| -> Option<f64> {
        let prefix = format!("global {name} = ");
        program
            .lines()
            .find_map(|l| l.trim().strip_prefix(prefix.as_str()))
            .and_then(|v| v.trim().parse().ok())
    };
    let watchdog_hz = program.lines().find_map(|l| {
        let rest = l
            .trim()
            .strip_prefix("rtde_set_watchdog(\"input_int_register_25\",")?;
        rest.split(',').next()?.trim().parse::<f64>().ok()
    })?;
    Some(ScriptParams {
        max_speed: global("max_speed")?,
        accel: global("accel")?,
        command_timeout: global("command_timeout")?,
        watchdog_hz,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_then_parse_round_trips() {
        let p = ScriptParams {
            max_speed: 0.02,
            accel: 0.5,
            command_timeout: 0.5,
            watchdog_hz: 2.0,
        };
        let text = render(&p);
        assert!(!text.contains("{{"), "unfilled placeholder in\n{text}");
        assert_eq!(parse(&text), Some(p));
        assert_eq!(parse("def other():\n  stopl(1)\nend\n"), None);
    }
}
