//! Prints the expert's pose and the nearest person every few seconds (debugging aid).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene_name = args.get(1).map(String::as_str).unwrap_or("hallway");
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let scene = ms3l_sim::scene::load(&ms3l_sim::scene::resolve(scene_name).unwrap()).unwrap();
    let config = ms3l_sim::SimConfig { seed, width: 16, height: 16, ..Default::default() };
    let mut sim = ms3l_sim::Sim::new(scene, config).unwrap();
    for f in 0..30 * 250 {
        sim.step(sim.expert_twist());
        if f == 600 {
            for q in &sim.crowd.people {
                println!(
                    "  person at ({:.2},{:.2}) v=({:.2},{:.2})",
                    q.position.x, q.position.y, q.velocity.x, q.velocity.y
                );
            }
        }
        if f % 150 == 0 {
            let p = sim.base.position;
            let near = sim
                .crowd
                .people
                .iter()
                .map(|q| ((q.position - p).length(), q.velocity.length()))
                .fold((f32::MAX, 0.0), |a, b| if b.0 < a.0 { b } else { a });
            println!(
                "t={:5.1} pos=({:.2},{:.2}) yaw={:.2} cmd={:?} nearest person {:.2} m at {:.2} m/s",
                f as f32 / 30.0,
                p.x,
                p.y,
                sim.base.yaw,
                (sim.expert_command().linear, sim.expert_command().angular),
                near.0,
                near.1
            );
        }
    }
}
