//! Criterion benches of the drivers' per-frame functions, so a regression shows: the Create 2
//! stream parser, the base driver's frame handling and tick, the sonar line parser.
//! `cargo bench -p ms3l-drivers` (release profile).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ms3l_drivers::create2::driver::{BaseDriver, DriverConfig, STREAM_IDS};
use ms3l_drivers::create2::emulator::Emulator;
use ms3l_drivers::create2::stream::StreamParser;
use ms3l_drivers::ultrasonic::{Echo, PairLine, parse_pair};
use ms3l_schemas::{BaseCmd, CommandSource};
use std::hint::black_box;

/// One second of the robot's stream (66 frames of the driver's 18 packets).
fn one_second_of_stream() -> Vec<u8> {
    let mut emu = Emulator::new();
    let driver = BaseDriver::new(DriverConfig::default(), 0).unwrap();
    let mut d = driver;
    emu.receive(&d.connect_bytes());
    emu.receive(&ms3l_drivers::create2::oi::drive_direct_twist(0.3, 0.2));
    let mut out = vec![];
    emu.advance(1.0, &mut out);
    out
}

fn benches(c: &mut Criterion) {
    let stream = one_second_of_stream();
    let mut g = c.benchmark_group("create2");
    g.throughput(Throughput::Bytes(stream.len() as u64));
    g.bench_function("stream_parser_1s", |b| {
        let mut p = StreamParser::new(&STREAM_IDS).unwrap();
        b.iter(|| {
            let mut n = 0;
            p.push(black_box(&stream), |_| n += 1);
            n
        })
    });
    g.bench_function("base_driver_1s", |b| {
        let mut d = BaseDriver::new(DriverConfig::default(), 0).unwrap();
        let mut out = Vec::with_capacity(64);
        let mut now = 0u64;
        b.iter(|| {
            now += 1_000_000_000;
            d.on_command(now, &BaseCmd::new(0.3, 0.2, CommandSource::Nav));
            d.on_bytes(
                now,
                black_box(&stream),
                |s| {
                    black_box(s);
                },
                |_| {},
            );
            out.clear();
            d.tick(now, &mut out);
        })
    });
    g.finish();
    let line = PairLine { seq: 812, left: Echo::Range(1234), right: Echo::NoEcho }.encode();
    c.bench_function("sonar_pair_line", |b| b.iter(|| parse_pair(black_box(line.trim_end()))));
}

criterion_group!(hot_paths, benches);
criterion_main!(hot_paths);
