//! The dome controller on a Raspberry Pi Pico. All protocol and safety logic lives in
//! `rgbn-controller` (tested on the host); this file only wires the RP2040's peripherals
//! to its `Board` trait and runs the main loop. Pinout (see docs/hardware.md):
//!
//! * GP0 / GP1: UART0 TX / RX to the host, 115200 8N1 (a USB-serial adaptor).
//! * GP2..GP9: PWM to 8 LED driver inputs, channels 0..7 (30.5 kHz, 12-bit).
//! * GP14: camera trigger out, to the LED of an optocoupler across the shutter release.
//! * GP15: flash-sync in, from an optocoupler pulling the pin low while the shutter is
//!   open (internal pull-up).
#![no_std]
#![no_main]

use embedded_hal::digital::{InputPin, OutputPin};
use embedded_hal::pwm::SetDutyCycle;
use panic_halt as _;
use rgbn_controller::protocol::FirmwareVersion;
use rgbn_controller::{Board, Config, Controller};
use rp2040_hal as hal;

use hal::clocks::Clock as _;
use hal::fugit::{ExtU32 as _, RateExtU32 as _};
use hal::gpio::bank0::{Gpio14, Gpio15};
use hal::gpio::{FunctionSioInput, FunctionSioOutput, FunctionUart, Pin, PullDown, PullUp};
use hal::pac;
use hal::pwm::{FreeRunning, Pwm1, Pwm2, Pwm3, Pwm4, Slice};
use hal::uart::{DataBits, StopBits, UartConfig, UartPeripheral};

/// The second-stage bootloader for the Pico's W25Q080 flash, placed at 0x10000000 by
/// memory.x. Without it the boot ROM finds no valid image and stays in BOOTSEL mode.
#[allow(unsafe_code)] // a `link_section` static is flagged as unsafe; it holds only data
#[link_section = ".boot2"]
#[used]
pub static BOOT2: [u8; 256] = rp2040_boot2::BOOT_LOADER_W25Q080;

const XTAL_FREQ_HZ: u32 = 12_000_000;
const BAUD_RATE: u32 = 115_200;
/// 12-bit PWM: 125 MHz / 4096 ≈ 30.5 kHz, fast enough that even short rolling-shutter
/// exposures see no banding from it.
const PWM_TOP: u16 = 4095;
/// A hung main loop stops feeding this and the chip reboots, which turns every output
/// off and sends a fresh banner.
const HW_WATCHDOG_MS: u32 = 50;

const CONFIG: Config = Config {
    firmware: FirmwareVersion {
        major: 0,
        minor: 1,
        patch: 0,
    },
    ..Config::DEFAULT
};

struct Leds {
    s1: Slice<Pwm1, FreeRunning>,
    s2: Slice<Pwm2, FreeRunning>,
    s3: Slice<Pwm3, FreeRunning>,
    s4: Slice<Pwm4, FreeRunning>,
}

impl Leds {
    fn set(&mut self, channel: u16, level: u16) {
        // Scale 0..=65535 onto 0..=TOP+1, where TOP+1 holds the output high (fully on).
        let duty = ((u32::from(level) * (u32::from(PWM_TOP) + 1) + 32_767) / 65_535) as u16;
        // The channel's error type is Infallible.
        let _ = match channel {
            0 => self.s1.channel_a.set_duty_cycle(duty),
            1 => self.s1.channel_b.set_duty_cycle(duty),
            2 => self.s2.channel_a.set_duty_cycle(duty),
            3 => self.s2.channel_b.set_duty_cycle(duty),
            4 => self.s3.channel_a.set_duty_cycle(duty),
            5 => self.s3.channel_b.set_duty_cycle(duty),
            6 => self.s4.channel_a.set_duty_cycle(duty),
            7 => self.s4.channel_b.set_duty_cycle(duty),
            _ => Ok(()),
        };
    }
}

struct Pico {
    leds: Leds,
    trigger_out: Pin<Gpio14, FunctionSioOutput, PullDown>,
    trigger_in: Pin<Gpio15, FunctionSioInput, PullUp>,
    timer: hal::Timer,
    rosc: hal::rosc::RingOscillator<hal::rosc::Enabled>,
}

impl Board for Pico {
    fn channel_count(&self) -> u16 {
        8
    }

    fn set_level(&mut self, channel: u16, level: u16) {
        self.leds.set(channel, level);
    }

    fn set_trigger_out(&mut self, high: bool) {
        let _ = if high {
            self.trigger_out.set_high()
        } else {
            self.trigger_out.set_low()
        };
    }

    fn trigger_in(&mut self) -> bool {
        // The optocoupler pulls the pin low while the shutter is open.
        self.trigger_in.is_low().unwrap_or(false)
    }

    fn now_us(&mut self) -> u64 {
        self.timer.get_counter().ticks()
    }

    fn random_u16(&mut self) -> u16 {
        (0..16).fold(0u16, |acc, _| (acc << 1) | u16::from(self.rosc.get_random_bit()))
    }
}

#[hal::entry]
fn main() -> ! {
    let Some(mut pac) = pac::Peripherals::take() else {
        panic!("peripherals taken twice");
    };
    let mut watchdog = hal::Watchdog::new(pac.WATCHDOG);
    let Ok(clocks) = hal::clocks::init_clocks_and_plls(
        XTAL_FREQ_HZ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    ) else {
        panic!("clock setup failed");
    };
    let sio = hal::Sio::new(pac.SIO);
    let pins = hal::gpio::Pins::new(pac.IO_BANK0, pac.PADS_BANK0, sio.gpio_bank0, &mut pac.RESETS);

    let uart_pins = (
        pins.gpio0.into_function::<FunctionUart>(),
        pins.gpio1.into_function::<FunctionUart>(),
    );
    let Ok(uart) = UartPeripheral::new(pac.UART0, uart_pins, &mut pac.RESETS).enable(
        UartConfig::new(BAUD_RATE.Hz(), DataBits::Eight, None, StopBits::One),
        clocks.peripheral_clock.freq(),
    ) else {
        panic!("uart setup failed");
    };

    let mut slices = hal::pwm::Slices::new(pac.PWM, &mut pac.RESETS);
    let mut s1 = slices.pwm1;
    let mut s2 = slices.pwm2;
    let mut s3 = slices.pwm3;
    let mut s4 = slices.pwm4;
    s1.set_top(PWM_TOP);
    s2.set_top(PWM_TOP);
    s3.set_top(PWM_TOP);
    s4.set_top(PWM_TOP);
    s1.channel_a.output_to(pins.gpio2);
    s1.channel_b.output_to(pins.gpio3);
    s2.channel_a.output_to(pins.gpio4);
    s2.channel_b.output_to(pins.gpio5);
    s3.channel_a.output_to(pins.gpio6);
    s3.channel_b.output_to(pins.gpio7);
    s4.channel_a.output_to(pins.gpio8);
    s4.channel_b.output_to(pins.gpio9);
    s1.enable();
    s2.enable();
    s3.enable();
    s4.enable();
    slices.pwm0.disable();

    let board = Pico {
        leds: Leds { s1, s2, s3, s4 },
        trigger_out: pins.gpio14.into_push_pull_output(),
        trigger_in: pins.gpio15.into_pull_up_input(),
        timer: hal::Timer::new(pac.TIMER, &mut pac.RESETS, &clocks),
        rosc: hal::rosc::RingOscillator::new(pac.ROSC).initialize(),
    };
    // Controller::new writes every channel off before anything else runs.
    let mut controller = Controller::new(board, CONFIG);
    watchdog.start(HW_WATCHDOG_MS.millis());
    uart.write_full_blocking(controller.banner());

    let mut rx = [0u8; 32];
    loop {
        watchdog.feed();
        // Overrun and framing errors surface as a bad frame in the decoder: the host
        // retries, so they need no handling here.
        if let Ok(n) = uart.read_raw(&mut rx) {
            for &byte in &rx[..n] {
                if let Some(reply) = controller.receive(byte) {
                    uart.write_full_blocking(reply);
                }
            }
        }
        controller.poll();
    }
}
