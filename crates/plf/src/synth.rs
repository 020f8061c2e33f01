//! Deterministic synthetic passenger history with the shape of the real line-11 data.
//!
//! Used wherever no data directory is given. From a seed it makes boardings, daily weather
//! and a calendar for `days` days from `start` (default 2014-08-01, 136 days, like the shared
//! data). The shape (see the shared data README):
//! - workdays follow the mean line-11 workday profile: peak at 08:00, second peak 17-18:00;
//! - weekends follow a flatter profile peaking at 09:00, public holidays are lower still;
//! - the public holidays and make-up workdays are the official PRC 2014/2015 schedule;
//! - weather is a seeded Markov chain (wetter in summer), temperatures fall from summer to
//!   winter, and rain lowers ridership (more for heavier rain; night rain lowers the evening);
//! - a day-level and an hour-level multiplicative noise;
//! - optionally two injected outage days (one with missing hours, one nearly empty), so that
//!   the cleaning step has something to report, as in the real data.

use chrono::{Datelike, NaiveDate, Weekday};
use serde::{Deserialize, Serialize};

use crate::data::{
    Boardings, Calendar, DailyWeather, Dataset, DayType, WeatherCondition, WeatherTable,
};
use rand::Rng;

use crate::rng::{normal, seeded, SplitMix64};

/// Hours covered by the profiles: 06..=21.
pub const FIRST_HOUR: u8 = 6;
/// Number of profile hours.
pub const N_HOURS: usize = 16;

/// Synthetic-history parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthParams {
    pub seed: u64,
    pub line: u32,
    pub start: NaiveDate,
    pub days: usize,
    /// Mean workday boardings per hour, 06..=21 (line 11's mean workday profile).
    pub workday_profile_passengers_per_hour: [f64; N_HOURS],
    /// Mean weekend boardings per hour, 06..=21.
    pub weekend_profile_passengers_per_hour: [f64; N_HOURS],
    /// Public holidays relative to a weekend day.
    pub holiday_factor: f64,
    /// Ridership loss per step of rain intensity (weather code above `thundershower`'s 5,
    /// plus 1 for showers), fraction per step.
    pub rain_loss_per_step: f64,
    /// Ridership change per °C of the daily high above 25 °C (negative = fewer riders when hot).
    pub temp_effect_per_c: f64,
    /// Standard deviation of the day-level multiplicative noise.
    pub day_noise_sd: f64,
    /// Standard deviation of the hour-level multiplicative noise.
    pub hour_noise_sd: f64,
    /// Inject two outage days (days 12 and 14 from the start).
    pub inject_outages: bool,
}

impl Default for SynthParams {
    fn default() -> Self {
        Self {
            seed: 2014,
            line: 11,
            start: NaiveDate::from_ymd_opt(2014, 8, 1).unwrap_or_default(),
            days: 136,
            workday_profile_passengers_per_hour: [
                1790.0, 4699.0, 5454.0, 3814.0, 2896.0, 2269.0, 1783.0, 2070.0, 2211.0, 2382.0,
                2900.0, 3959.0, 4047.0, 2184.0, 1601.0, 1513.0,
            ],
            weekend_profile_passengers_per_hour: [
                1000.0, 2050.0, 3100.0, 3550.0, 3300.0, 3000.0, 2700.0, 2650.0, 2700.0, 2750.0,
                2900.0, 3000.0, 2800.0, 2150.0, 1750.0, 1600.0,
            ],
            holiday_factor: 0.9,
            rain_loss_per_step: 0.02,
            temp_effect_per_c: -0.002,
            day_noise_sd: 0.03,
            hour_noise_sd: 0.05,
            inject_outages: true,
        }
    }
}

/// The official PRC public holidays and make-up workdays of 2014-2015 (State Council).
fn official_day_type(date: NaiveDate) -> Option<DayType> {
    let ymd = (date.year(), date.month(), date.day());
    let holiday = matches!(
        ymd,
        (2014, 1, 1)
            | (2014, 1, 31)
            | (2014, 2, 1..=6)
            | (2014, 4, 5..=7)
            | (2014, 5, 1..=3)
            | (2014, 5, 31)
            | (2014, 6, 1..=2)
            | (2014, 9, 6..=8)
            | (2014, 10, 1..=7)
            | (2015, 1, 1..=3)
    );
    let makeup = matches!(
        ymd,
        (2014, 1, 26) | (2014, 2, 8) | (2014, 5, 4) | (2014, 9, 28) | (2014, 10, 11) | (2015, 1, 4)
    );
    if holiday {
        Some(DayType::Holiday)
    } else if makeup {
        Some(DayType::Workday)
    } else {
        None
    }
}

/// The day type of a date: the official schedule, else Saturday/Sunday are weekend.
pub fn day_type(date: NaiveDate) -> DayType {
    official_day_type(date).unwrap_or(match date.weekday() {
        Weekday::Sat | Weekday::Sun => DayType::Weekend,
        _ => DayType::Workday,
    })
}

/// Generates the synthetic dataset.
pub fn generate(p: &SynthParams) -> Dataset {
    let mut rng = seeded(p.seed);
    let mut boardings = Boardings::new();
    let mut weather = WeatherTable::default();
    let mut calendar = Calendar::default();
    let mut cond = WeatherCondition::Cloudy;
    for (i, date) in p.start.iter_days().take(p.days).enumerate() {
        let season = i as f64 / p.days.max(1) as f64; // 0 = start (summer) .. 1 = end (winter)
        let dt = day_type(date);
        calendar.insert(date, dt);

        // Weather: day condition from a Markov chain, night condition near it.
        let wet_prob = 0.45 - 0.25 * season;
        cond = next_condition(&mut rng, cond, wet_prob);
        let night = if rng.random::<f64>() < 0.6 {
            cond
        } else {
            next_condition(&mut rng, cond, wet_prob)
        };
        let temp_high_c = (34.0 - 17.0 * season.powf(1.3) + 1.5 * normal(&mut rng)
            - if cond.is_wet() { 1.5 } else { 0.0 })
        .round();
        let temp_low_c = (temp_high_c - 6.0 - 3.0 * rng.random::<f64>()).round();
        let wind = |rng: &mut SplitMix64| {
            let u = rng.random::<f64>();
            if u < 0.85 {
                3
            } else if u < 0.96 {
                4
            } else {
                5
            }
        };
        let w = DailyWeather {
            weather_day: cond,
            weather_night: night,
            temp_high_c,
            temp_low_c,
            wind_force_day: wind(&mut rng),
            wind_force_night: wind(&mut rng),
        };
        weather.insert(date, w);

        // Boardings.
        let (profile, factor) = match dt {
            DayType::Workday => (&p.workday_profile_passengers_per_hour, 1.0),
            DayType::Weekend => (&p.weekend_profile_passengers_per_hour, 1.0),
            DayType::Holiday => (&p.weekend_profile_passengers_per_hour, p.holiday_factor),
        };
        let rain_steps = |c: WeatherCondition| f64::from(c.code().saturating_sub(3));
        let day_factor = factor
            * (1.0 - p.rain_loss_per_step * rain_steps(w.weather_day))
            * (1.0 + p.temp_effect_per_c * (w.temp_high_c - 25.0))
            * (1.0 + p.day_noise_sd * normal(&mut rng));
        let evening_factor = 1.0 - p.rain_loss_per_step * rain_steps(w.weather_night);
        for (k, base) in profile.iter().enumerate() {
            let hour = FIRST_HOUR + k as u8;
            let ev = if hour >= 18 { evening_factor } else { 1.0 };
            let noise = 1.0 + p.hour_noise_sd * normal(&mut rng);
            let count = (base * day_factor * ev * noise).round().max(0.0) as u32;
            boardings.insert(date, hour, count);
        }
        if p.inject_outages && (i == 12 || i == 14) {
            for (k, _) in profile.iter().enumerate() {
                let hour = FIRST_HOUR + k as u8;
                if i == 12 && k >= 2 {
                    // Only the first two hours were recorded.
                    boardings.remove(date, hour);
                } else if i == 14 {
                    let c = boardings.get(date, hour).unwrap_or(0);
                    boardings.insert(date, hour, c / 25);
                }
            }
        }
    }
    let source = format!("synthetic (seed {})", p.seed);
    // Every boarding date has weather and a calendar row by construction.
    Dataset::from_parts(p.line, source, boardings, weather, calendar)
}

/// One step of the weather chain: stay with probability 0.5, else draw dry or wet.
fn next_condition(rng: &mut SplitMix64, cur: WeatherCondition, wet_prob: f64) -> WeatherCondition {
    use WeatherCondition as W;
    if rng.random::<f64>() < 0.5 {
        return cur;
    }
    if rng.random::<f64>() < wet_prob {
        let wet = [
            (W::Shower, 0.1),
            (W::Thundershower, 0.3),
            (W::LightRain, 0.3),
            (W::LightToModerateRain, 0.06),
            (W::ModerateRain, 0.1),
            (W::ModerateToHeavyRain, 0.06),
            (W::HeavyRain, 0.06),
            (W::HeavyRainToRainstorm, 0.02),
        ];
        pick(rng, &wet)
    } else {
        let dry = [
            (W::Sunny, 0.45),
            (W::Cloudy, 0.42),
            (W::Overcast, 0.1),
            (W::Haze, 0.03),
        ];
        pick(rng, &dry)
    }
}

fn pick(rng: &mut SplitMix64, table: &[(WeatherCondition, f64)]) -> WeatherCondition {
    let total: f64 = table.iter().map(|(_, w)| w).sum();
    let mut u = rng.random::<f64>() * total;
    for &(c, w) in table {
        if u < w {
            return c;
        }
        u -= w;
    }
    table[table.len() - 1].0
}
