//! The privileged observation: what the simulator knows and the drone does not, for an
//! asymmetric critic (the learner's value function may read it during training; the actor and
//! the deployed ONNX contract never do).
//!
//! Layout, `PRIVILEGED_LEN` values in the world frame H, raw SI units:
//!
//! ```text
//! [ 2-vectors (PRIVILEGED_VECTORS of them, x then y)                | scalars (PRIVILEGED_SCALARS) ]
//!   per dynamic slot d: centre - drone (m), velocity - drone's (m/s)   per dynamic slot: surface distance (m), present (0/1)
//!   per static slot s:  centre - drone (m)                             per static slot:  surface distance (m), present (0/1)
//!   nearest x wall, nearest y wall: drone -> wall (m, at most PRIVILEGED_RANGE long)
//! ```
//!
//! Slots hold the `PRIVILEGED_DYNAMIC` nearest dynamic and the `PRIVILEGED_STATIC` nearest static
//! obstacles within [`PRIVILEGED_RANGE`] by surface distance, nearest first; an empty slot has
//! zero vectors, distance [`PRIVILEGED_RANGE`] and present 0. The 2-vectors come first so that a
//! goal-frame network can turn all of them with one rotation; [`privileged_scale`] maps every
//! value to about [-1, 1].

use crate::world::World;

/// Dynamic obstacles described, nearest first.
pub const PRIVILEGED_DYNAMIC: usize = 6;
/// Static obstacles described, nearest first.
pub const PRIVILEGED_STATIC: usize = 4;
/// Obstacles farther than this (surface distance, m) are left out; it is also the distance of an
/// empty slot.
pub const PRIVILEGED_RANGE: f32 = 10.0;
/// The 2-vectors at the head of the layout.
pub const PRIVILEGED_VECTORS: usize = 2 * PRIVILEGED_DYNAMIC + PRIVILEGED_STATIC + 2;
/// The scalars after them.
pub const PRIVILEGED_SCALARS: usize = 2 * PRIVILEGED_DYNAMIC + 2 * PRIVILEGED_STATIC;
/// Values per privileged observation.
pub const PRIVILEGED_LEN: usize = 2 * PRIVILEGED_VECTORS + PRIVILEGED_SCALARS;

/// Metres and metres per second that map to 1 in [`privileged_scale`].
const POSITION_UNIT: f32 = PRIVILEGED_RANGE;
const SPEED_UNIT: f32 = 6.0;

/// The multiplicative scale of each value of the layout (positions / 10 m, velocities / 6 m/s,
/// distances / 10 m, flags 1).
pub fn privileged_scale() -> [f32; PRIVILEGED_LEN] {
    let mut s = [1.0; PRIVILEGED_LEN];
    let mut v = 0;
    for _ in 0..PRIVILEGED_DYNAMIC {
        s[2 * v..2 * v + 2].fill(1.0 / POSITION_UNIT);
        s[2 * v + 2..2 * v + 4].fill(1.0 / SPEED_UNIT);
        v += 2;
    }
    s[2 * v..2 * PRIVILEGED_VECTORS].fill(1.0 / POSITION_UNIT);
    for k in 0..PRIVILEGED_DYNAMIC + PRIVILEGED_STATIC {
        s[2 * PRIVILEGED_VECTORS + 2 * k] = 1.0 / PRIVILEGED_RANGE;
    }
    s
}

/// Which values of the layout describe the `k` nearest dynamic obstacles (1) and which do not
/// (0): each of those slots' offset, relative velocity, surface distance and presence flag. A
/// loss weighted by it reads only the moving obstacles nearest the drone, the ones it must dodge
/// next. `k` above [`PRIVILEGED_DYNAMIC`] reads as all of them.
pub fn dynamic_slots_mask(k: usize) -> [f32; PRIVILEGED_LEN] {
    let mut m = [0.0; PRIVILEGED_LEN];
    for slot in 0..k.min(PRIVILEGED_DYNAMIC) {
        m[4 * slot..4 * slot + 4].fill(1.0);
        let sc = 2 * PRIVILEGED_VECTORS + 2 * slot;
        m[sc..sc + 2].fill(1.0);
    }
    m
}

/// Writes the privileged observation of a drone at `pos` (flight height `pos[2]`) moving at
/// `vel` into `out` (`PRIVILEGED_LEN` values).
///
/// # Panics
/// If `out` does not hold `PRIVILEGED_LEN` values (a caller's bug, not input).
pub fn write(world: &World, pos: [f32; 3], vel: [f32; 3], out: &mut [f32]) {
    assert_eq!(out.len(), PRIVILEGED_LEN, "a privileged observation has {PRIVILEGED_LEN} values");
    out.fill(0.0);
    let p = [pos[0], pos[1]];
    let nearest = |mut d: Vec<(f32, usize)>, k: usize| {
        d.retain(|(dist, _)| *dist <= PRIVILEGED_RANGE);
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d.truncate(k);
        d
    };
    let dynamic = nearest(
        (0..world.dynamics.len()).map(|i| (world.dynamic_distance(i, p, pos[2]), i)).collect(),
        PRIVILEGED_DYNAMIC,
    );
    let statics =
        nearest(world.statics.iter().enumerate().map(|(i, o)| (o.distance(p), i)).collect(), PRIVILEGED_STATIC);
    let scalars = 2 * PRIVILEGED_VECTORS;
    for slot in 0..PRIVILEGED_DYNAMIC {
        let (vec_at, sc_at) = (4 * slot, scalars + 2 * slot);
        match dynamic.get(slot) {
            Some(&(dist, i)) => {
                let o = &world.dynamics[i];
                out[vec_at..vec_at + 4].copy_from_slice(&[
                    o.pos[0] - p[0],
                    o.pos[1] - p[1],
                    o.vel[0] - vel[0],
                    o.vel[1] - vel[1],
                ]);
                out[sc_at..sc_at + 2].copy_from_slice(&[dist, 1.0]);
            }
            None => out[sc_at] = PRIVILEGED_RANGE,
        }
    }
    for slot in 0..PRIVILEGED_STATIC {
        let (vec_at, sc_at) = (4 * PRIVILEGED_DYNAMIC + 2 * slot, scalars + 2 * (PRIVILEGED_DYNAMIC + slot));
        match statics.get(slot) {
            Some(&(dist, i)) => {
                let o = &world.statics[i];
                out[vec_at..vec_at + 2].copy_from_slice(&[o.center[0] - p[0], o.center[1] - p[1]]);
                out[sc_at..sc_at + 2].copy_from_slice(&[dist, 1.0]);
            }
            None => out[sc_at] = PRIVILEGED_RANGE,
        }
    }
    let walls = 4 * PRIVILEGED_DYNAMIC + 2 * PRIVILEGED_STATIC;
    // Walls farther than the range read as at the range (a benchmark world's walls may be far).
    let towards =
        |x: f32| (if x < 0.0 { -(world.half + x) } else { world.half - x }).clamp(-PRIVILEGED_RANGE, PRIVILEGED_RANGE);
    out[walls..walls + 4].copy_from_slice(&[towards(p[0]), 0.0, 0.0, towards(p[1])]);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::world::StaticShape;

    #[test]
    fn the_dynamic_slots_mask_picks_the_nearest_moving_obstacles_values() {
        // Layout: 6 dynamic slots x 4 (offset, velocity), 4 static x 2, 2 walls x 2 = 36 vector
        // values, then 6 x 2 + 4 x 2 = 20 scalars: 56.
        assert_eq!(PRIVILEGED_LEN, 56);
        let m = dynamic_slots_mask(2);
        let ones: Vec<usize> = (0..PRIVILEGED_LEN).filter(|&i| m[i] == 1.0).collect();
        // Slots 0 and 1: values 0..8, and the scalars at 36..40 (distance, present per slot).
        assert_eq!(ones, vec![0, 1, 2, 3, 4, 5, 6, 7, 36, 37, 38, 39]);
        assert!(m.iter().all(|&x| x == 0.0 || x == 1.0));
        assert!(dynamic_slots_mask(0).iter().all(|&x| x == 0.0));
        assert_eq!(dynamic_slots_mask(99), dynamic_slots_mask(PRIVILEGED_DYNAMIC));
        assert_eq!(dynamic_slots_mask(PRIVILEGED_DYNAMIC).iter().sum::<f32>(), 36.0);
        // The mask lines up with what `write` puts in a slot.
        let mut w = World::new(20.0);
        w.add_dynamic([0.0, -2.0], 1.5, [1.0, 0.5], 0.25);
        let mut out = [0.0; PRIVILEGED_LEN];
        write(&w, [0.0, 0.0, 1.5], [0.0, 0.0, 0.0], &mut out);
        // The one obstacle fills slot 0, which the mask of 1 covers; the other dynamic slots'
        // vector values (4..24), outside it, are empty.
        let m1 = dynamic_slots_mask(1);
        assert!(m1[..4].iter().all(|&x| x == 1.0) && m1[4..4 * PRIVILEGED_DYNAMIC].iter().all(|&x| x == 0.0));
        assert!(out[..4].iter().any(|&x| x != 0.0), "{:?}", &out[..4]);
        assert!(out[4..4 * PRIVILEGED_DYNAMIC].iter().all(|&x| x == 0.0), "{:?}", &out[4..4 * PRIVILEGED_DYNAMIC]);
        assert_eq!((out[36], out[37]), (1.75, 1.0));
    }

    #[test]
    fn the_layout_holds_the_nearest_obstacles_first_and_the_walls() {
        let mut w = World::new(20.0); // walls at +-10
        w.add_dynamic([3.0, 1.0], 1.5, [1.0, -2.0], 0.5); // 2.5 m from the drone's surface... centre 3.16 m
        w.add_dynamic([0.0, -2.0], 1.5, [0.0, 0.0], 0.25); // 1.75 m: the nearest
        w.add_dynamic([9.0, 9.0], 1.5, [0.0, 0.0], 0.5); // 12.7 m - 0.5: out of range
        w.add_static(StaticShape::Cylinder { r: 1.0 }, [-4.0, 0.0], 0.0, 3.0); // 3 m
        let mut out = [f32::NAN; PRIVILEGED_LEN];
        write(&w, [0.0, 0.0, 1.5], [2.0, 0.0, 0.0], &mut out);
        let s = 2 * PRIVILEGED_VECTORS;
        // Slot 0: the ball at (0, -2), r 0.25, still: 2 - 0.25 = 1.75 m; relative velocity -v.
        assert_eq!(&out[0..4], &[0.0, -2.0, -2.0, 0.0]);
        assert_eq!(&out[s..s + 2], &[1.75, 1.0]);
        // Slot 1: the ball at (3, 1), r 0.5, velocity (1, -2).
        assert_eq!(&out[4..8], &[3.0, 1.0, -1.0, -2.0]);
        assert!((out[s + 2] - (10f32.sqrt() - 0.5)).abs() < 1e-6);
        assert_eq!(out[s + 3], 1.0);
        // The far ball is left out: slots 2.. are empty.
        assert!(out[8..4 * PRIVILEGED_DYNAMIC].iter().all(|&x| x == 0.0));
        assert_eq!(&out[s + 4..s + 6], &[PRIVILEGED_RANGE, 0.0]);
        // Static slot 0: the cylinder at (-4, 0), 3 m away.
        let st = 4 * PRIVILEGED_DYNAMIC;
        assert_eq!(&out[st..st + 2], &[-4.0, 0.0]);
        let ss = s + 2 * PRIVILEGED_DYNAMIC;
        assert!((out[ss] - 3.0).abs() < 1e-6, "{}", out[ss]);
        assert_eq!(out[ss + 1], 1.0);
        assert_eq!(&out[ss + 2..ss + 4], &[PRIVILEGED_RANGE, 0.0], "the second static slot is empty");
        // Walls: 10 m to +x and to +y from the centre.
        let wl = 4 * PRIVILEGED_DYNAMIC + 2 * PRIVILEGED_STATIC;
        assert_eq!(&out[wl..wl + 4], &[10.0, 0.0, 0.0, 10.0]);
        write(&w, [-7.0, 8.5, 1.5], [0.0; 3], &mut out);
        assert_eq!(&out[wl..wl + 4], &[-3.0, 0.0, 0.0, 1.5], "the nearer wall on each axis, pointing at it");
        let far = World::new(100.0);
        write(&far, [0.0, 0.0, 1.5], [0.0; 3], &mut out);
        assert_eq!(&out[wl..wl + 4], &[10.0, 0.0, 0.0, 10.0], "walls beyond the range read as at the range");
    }

    #[test]
    fn the_scale_maps_each_kind_of_value_to_its_unit() {
        let s = privileged_scale();
        assert_eq!(&s[0..4], &[0.1, 0.1, 1.0 / 6.0, 1.0 / 6.0], "dynamic slot: position, velocity");
        let st = 4 * PRIVILEGED_DYNAMIC;
        assert!(s[st..2 * PRIVILEGED_VECTORS].iter().all(|&x| x == 0.1), "statics and walls are positions");
        let sc = 2 * PRIVILEGED_VECTORS;
        assert_eq!(&s[sc..sc + 2], &[0.1, 1.0], "distance, flag");
        assert_eq!(PRIVILEGED_LEN, 2 * 18 + 20);
    }
}
