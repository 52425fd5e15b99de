//! The per-tick trajectory CSV, the same columns for every execution mode: `kestrel sim
//! --trajectory` writes it from the in-process loop, the monitor of `kestrel fly` from the
//! channel messages (`[record] trajectory = true`), `kestrel report --csv` from a re-run of the
//! flight log ([`write_replayed_row`]).

use std::fs::File;
use std::io::Write;
use std::path::Path;

use controller::Command;
use plant::{State, Thrusts};

/// The CSV header.
pub const HEADER: &str = "t,x_d,y_d,z_d,phi_d,theta_d,psi_d,x,y,z,vx,vy,vz,phi,theta,psi,phidot,thetadot,psidot,\
x_m,y_m,z_m,phi_m,theta_m,psi_m,d_x,d_y,d_z,d_phi,d_theta,d_psi,dhat_z,dhat_phi,dhat_theta,dhat_psi,T1,T2,T3,T4,ground_effect,touched_down";

/// Every value at time t: references of the command, true and measured state, the disturbance
/// held over the step that starts at t (d_x, d_y, d_z, d_phi, d_theta, d_psi), d_hat, and the
/// thrusts applied over that step, and `touched_down`: 1 from the tick a step ended on the
/// ground on (in `land`, the touchdown tick and the two seconds the run goes on after it, which
/// no figure scores), else 0.
#[derive(Debug, Clone, Copy)]
pub struct Row<'a> {
    pub time: f64,
    pub command: &'a Command,
    pub truth: &'a State,
    pub measured: &'a State,
    pub disturbance: &'a [f64; 6],
    pub estimate: &'a [f64; 4],
    pub applied: &'a Thrusts,
    pub ground_effect: f64,
    /// The plant's `on_ground` flag at this tick (latched from touchdown on in `land`).
    pub touched_down: bool,
}

/// A trajectory CSV at `path` (the `csv` crate's writer, 64 KiB buffered), its header written.
pub fn create(path: &Path) -> csv::Result<csv::Writer<File>> {
    let mut out = csv::WriterBuilder::new().buffer_capacity(1 << 16).from_path(path)?;
    out.write_record(HEADER.split(','))?;
    Ok(out)
}

/// Write one row, full precision (shortest round-trip form), without allocating: each value is
/// formatted into a buffer on the stack and handed to the writer as a field.
pub fn write_row<W: Write>(out: &mut csv::Writer<W>, row: &Row) -> csv::Result<()> {
    let c = row.command;
    let groups: [&[f64]; 11] = [
        &[row.time],
        &c.position_reference,
        &c.attitude_reference,
        &[c.yaw_reference],
        &row.truth.to_array(),
        row.measured.position.as_slice(),
        row.measured.attitude.as_slice(),
        row.disturbance,
        row.estimate,
        row.applied,
        &[row.ground_effect],
    ];
    for value in groups.iter().flat_map(|g| g.iter()) {
        write_number(out, *value)?;
    }
    out.write_field(if row.touched_down { "1" } else { "0" })?;
    out.write_record(None::<&[u8]>)
}

/// One f64 field in its shortest round-trip form, as `{:?}` writes it (NaN reads back as NaN).
///
/// `ryu` writes the same digits about three times faster (49 against 140 ns a value here), which
/// is a third of the monitor's work per tick: in lockstep the monitor is what the plant waits
/// for once its buffer is full. The two differ in form in one range only: `{:?}` writes
/// 1e-5 <= |v| < 1e-4 with an exponent ("2.5e-5"), `ryu` without ("0.000025"); there `{:?}` is
/// kept, so the text is the same. (Where a 17-digit form ends on an exact tie, as only values of
/// 1e10 and more can, the last digit may differ; both read back to the same bits.)
pub fn write_number<W: Write>(out: &mut csv::Writer<W>, value: f64) -> csv::Result<()> {
    if (1e-5..1e-4).contains(&value.abs()) {
        // The longest form, "-1.7976931348623157e308", has 23 bytes.
        let mut buffer = [0u8; 32];
        let mut cursor = std::io::Cursor::new(&mut buffer[..]);
        write!(cursor, "{value:?}")?;
        let length = cursor.position() as usize;
        return out.write_field(&buffer[..length]);
    }
    out.write_field(ryu::Buffer::new().format(value))
}

/// Write the row of one tick of a re-run flight (`kestrel report --csv`, [`crate::replay::restore`]):
/// the monitor's row of that tick. `served_yet`: a command has been applied on time at this
/// tick or before; until then the references are NaN, as the monitor writes them.
pub fn write_replayed_row<W: Write>(out: &mut csv::Writer<W>, tick: &crate::replay::ReplayTick, served_yet: bool) -> csv::Result<()> {
    let unknown =
        Command { position_reference: [f64::NAN; 3], yaw_reference: f64::NAN, attitude_reference: [f64::NAN; 2], ..Command::default() };
    let command = if served_yet { tick.applied.to_command() } else { unknown };
    let truth = crate::channels::Truth::of(tick.sample);
    write_row(
        out,
        &Row {
            time: tick.sample.time,
            command: &command,
            truth: &tick.sample.truth,
            measured: &tick.sample.measured,
            disturbance: &truth.disturbance,
            estimate: &tick.estimate.unwrap_or([f64::NAN; 4]),
            applied: &tick.applied_thrusts,
            ground_effect: truth.ground_effect,
            touched_down: tick.sample.on_ground,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn written(value: f64) -> String {
        let mut out = csv::WriterBuilder::new().from_writer(Vec::new());
        write_number(&mut out, value).expect("a field");
        out.write_record(None::<&[u8]>).expect("a row");
        String::from_utf8(out.into_inner().expect("flushed")).expect("UTF-8").trim_end().to_string()
    }

    /// The same text as `{:?}`, at the edges of both forms and across the magnitudes a flight
    /// logs (a fixed xorshift stream of mantissas, exponents 1e-12 to 1e6).
    #[test]
    fn numbers_are_written_as_debug_writes_them() {
        let edges =
            [0.0, -0.0, 1.0, -1.0, 0.1, 1e-4, 9.999_999_999_999_999e-5, 1e-5, 9.9e-6, 2.5e-5, 1e15, 1e16, 9.9e15, 1e-7, 5e-324, f64::MAX];
        let special = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let stream: Vec<f64> = (0..200_000)
            .map(|_| {
                let mantissa = (next() >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                mantissa * 10f64.powi((next() % 19) as i32 - 12)
            })
            .collect();
        for value in edges.iter().chain(&special).chain(&stream) {
            assert_eq!(written(*value), format!("{value:?}"), "{value:e}");
        }
    }
}
