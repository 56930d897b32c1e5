//! Prints the evaluation start poses of the shipped scenes (`Scene::spread_starts`), as the
//! protocol lists them: `cargo run --release -p ms3l-sim --example starts [PER_DIRECTION]`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let per_direction: usize = std::env::args().nth(1).map_or(Ok(4), |a| a.parse())?;
    println!("| scene | pose | direction | x (m) | y (m) | heading (°) |");
    println!("|---|---|---|---|---|---|");
    for name in ["hallway", "hallway-busy", "classroom"] {
        let scene = ms3l_sim::scene::load(&ms3l_sim::scene::resolve(name)?)?;
        let starts = scene.spread_starts(per_direction).ok_or("no room for the start poses")?;
        for (k, s) in starts.iter().enumerate() {
            println!(
                "| {name} | {k} | {:?} | {:.2} | {:.2} | {:.0} |",
                s.direction,
                s.position.x,
                s.position.y,
                s.yaw_rad.to_degrees()
            );
        }
    }
    Ok(())
}
