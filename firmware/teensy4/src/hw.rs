//! The i.MX RT1062 peripherals behind `arm_firmware`'s traits.
//!
//! ```text
//!  Encoders  ENC1..3 quadrature decoders, phases routed from pads through XBAR1 (×4 in hardware)
//!  Motors    FlexPWM2 SM2 A/B + FlexPWM4 SM0 A at 20 kHz, a direction GPIO each, one shared enable
//!  Grip      ADC1 on A0 (10-bit), presence by range (see README: a pull-down reads an unplugged FSR as 0)
//!  Clock     GPT1 on PERCLK (1 MHz), extended to 64 bits
//!  Serial    USB CDC (usbd-serial) polled from the main loop; DTR from the host
//! ```
//!
//! Registers without a HAL driver (ENC, XBAR1, the daisy chain, RTWDOG) are
//! written through `imxrt-ral`, with the reference-manual names.

use arm_firmware::{Clock, Encoders, Grip, Motors, Serial};
use bsp::hal::{adc, flexpwm, gpio, gpt};
use bsp::ral;
use core::cell::Cell;
use teensy4_bsp as bsp;

/// PWM period in IPG counts: 150 MHz / 7500 = 20 kHz, above hearing and within H-bridge limits.
pub const PWM_PERIOD: i16 = 7500;

/// Grip readings below this (10-bit) mean no sensor: the pull-down wins over an unplugged FSR.
///
/// With the FSR's 100 kΩ parallel resistor (README) a fitted, untouched
/// sensor reads about 90; an unplugged one reads 0…10.
pub const GRIP_PRESENT_MIN: u16 = 40;

/// The three motor channels: PWM module, submodule and output of each.
pub struct Pwms {
    /// FlexPWM2: motor 1 on SM2 A (pin 6), motor 2 on SM2 B (pin 9).
    pub pwm2: flexpwm::Pwm,
    /// FlexPWM4: motor 3 on SM0 A (pin 22).
    pub pwm4: flexpwm::Pwm,
}

/// Everything the tick touches.
pub struct Board {
    /// PWM outputs.
    pub pwms: Pwms,
    /// Direction pins of motors 1..3 (high = positive duty).
    pub dir: [gpio::Output; 3],
    /// The drivers' shared enable (high = on).
    pub enable: gpio::Output,
    /// ADC1 and the grip input.
    pub adc: adc::Adc,
    /// The FSR's ADC channel.
    pub grip: adc::AnalogInput,
    /// ENC1 (joint 1).
    pub enc1: ral::enc::Instance<1>,
    /// ENC2 (joint 2).
    pub enc2: ral::enc::Instance<2>,
    /// ENC3 (joint 3).
    pub enc3: ral::enc::Instance<3>,
}

/// Configure one submodule for edge-aligned 20 kHz PWM, outputs off.
pub fn setup_pwm(pwm: &mut flexpwm::Pwm, sm: flexpwm::SM, channels: &[flexpwm::Channel]) {
    pwm.set_debug_enable(sm, true);
    pwm.set_wait_enable(sm, true);
    pwm.set_clock_select(sm, flexpwm::ClockSelect::Ipg);
    pwm.set_prescaler(sm, flexpwm::Prescaler::Prescaler1);
    pwm.set_pair_operation(sm, flexpwm::PairOperation::Independent);
    pwm.set_load_mode(sm, flexpwm::LoadMode::reload_full());
    pwm.set_load_frequency(sm, 1);
    pwm.set_initial_count(sm, 0);
    pwm.set_value(sm, flexpwm::FULL_RELOAD_VALUE_REGISTER, PWM_PERIOD - 1);
    for &ch in channels {
        pwm.set_turn_on(sm, ch, 0);
        pwm.set_turn_off(sm, ch, 0);
        pwm.set_output_enable(pwm.output_enable(ch) | sm.mask(), ch);
    }
    pwm.set_load_ok(sm.mask());
    pwm.set_run(pwm.run() | sm.mask());
}

/// `duty` (−32767…32767) as a compare count in 0…PWM_PERIOD.
fn width(duty: i16) -> i16 {
    let d = i32::from(duty.unsigned_abs().min(32767) as i16);
    // In range: d ≤ 32767, so the product fits i32 and the quotient ≤ PWM_PERIOD.
    (d * i32::from(PWM_PERIOD) / 32767) as i16
}

impl Motors for Board {
    fn drive(&mut self, _now_us: u64, duty: [i16; 3], enable: bool) {
        let duty = if enable { duty } else { [0; 3] };
        // Off first, so a disable never leaves a duty on for one more period.
        if !enable {
            self.enable.clear();
        }
        for (dir, d) in self.dir.iter().zip(duty) {
            if d >= 0 {
                dir.set();
            } else {
                dir.clear();
            }
        }
        let (sm2, sm0) = (flexpwm::SM::SM2, flexpwm::SM::SM0);
        let pwm2 = &mut self.pwms.pwm2;
        pwm2.set_turn_off(sm2, flexpwm::Channel::A, width(duty[0]));
        pwm2.set_turn_off(sm2, flexpwm::Channel::B, width(duty[1]));
        pwm2.set_load_ok(sm2.mask());
        let pwm4 = &mut self.pwms.pwm4;
        pwm4.set_turn_off(sm0, flexpwm::Channel::A, width(duty[2]));
        pwm4.set_load_ok(sm0.mask());
        if enable {
            self.enable.set();
        }
    }
}

/// Read a decoder's 32-bit position coherently: reading POSD latches UPOS/LPOS into the hold registers.
fn position<const N: u8>(enc: &ral::enc::Instance<N>) -> i32 {
    let _ = ral::read_reg!(ral::enc, enc, POSD);
    let hi = u32::from(ral::read_reg!(ral::enc, enc, UPOSH));
    let lo = u32::from(ral::read_reg!(ral::enc, enc, LPOSH));
    ((hi << 16) | lo) as i32
}

impl Encoders for Board {
    fn counts(&mut self) -> [i32; 3] {
        [
            position(&self.enc1),
            position(&self.enc2),
            position(&self.enc3),
        ]
    }
}

impl Grip for Board {
    fn read(&mut self) -> Option<u16> {
        let raw = self.adc.read_blocking(&mut self.grip);
        (raw >= GRIP_PRESENT_MIN).then_some(raw)
    }
}

/// Set up one ENC module: quadrature, filtered inputs, no modulus, position reset to 0.
pub fn setup_enc<const N: u8>(enc: &ral::enc::Instance<N>) {
    ral::write_reg!(ral::enc, enc, CTRL, 0);
    // Inputs sampled every 8 IPG clocks, 4 agreeing samples (≈ 0.2 µs): rejects
    // glitches, passes far more than a 1024-line encoder's edge rate.
    ral::write_reg!(ral::enc, enc, FILT, FILT_PER: 8, FILT_CNT: 3);
    ral::write_reg!(ral::enc, enc, CTRL2, 0);
    ral::write_reg!(ral::enc, enc, UINIT, 0);
    ral::write_reg!(ral::enc, enc, LINIT, 0);
    // Load the init value once; quadrature mode (PH1 = 0), counting up for A leading B.
    ral::write_reg!(ral::enc, enc, CTRL, SWIP: 1);
}

/// An XBAR1 output that has a select field: 0..=131, the outputs SEL0..SEL65
/// choose for (the i.MX RT1060's XBARA1). Only [`XbarOutput::new`] makes one,
/// so [`xbar_connect`] never addresses past the block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct XbarOutput(u8);

impl XbarOutput {
    /// The highest output with a select field.
    pub const LAST: u8 = 131;

    /// `output`, if it has a select field. `const`: a table of outputs is
    /// checked when the firmware is compiled.
    pub const fn new(output: u8) -> Option<Self> {
        if output <= Self::LAST {
            Some(Self(output))
        } else {
            None
        }
    }
}

/// Route XBAR1 input `input` (its low 7 bits, the select field's width) to
/// XBAR1 output `output`.
///
/// SELn holds the selections of outputs 2n (bits 0..6) and 2n+1 (bits 8..14);
/// the registers are consecutive 16-bit words from the block's base.
pub fn xbar_connect(input: u8, output: XbarOutput) {
    let base = ral::xbara1::XBARA1 as *mut u16;
    let output = output.0;
    // SAFETY: an XbarOutput is ≤ 131 (its only constructor checks), so
    // output / 2 ≤ 65 addresses SEL0..SEL65 inside XBARA1's register block;
    // volatile read-modify-write of a peripheral register we own (init, single core).
    unsafe {
        let reg = base.add(usize::from(output / 2));
        let shift = u16::from(output & 1) * 8;
        let v = core::ptr::read_volatile(reg);
        let v = (v & !(0x7F << shift)) | (u16::from(input & 0x7F) << shift);
        core::ptr::write_volatile(reg, v);
    }
}

/// GPT1 at 1 MHz as a 64-bit µs clock (the main loop reads it far more often than the 71.6 min wrap).
///
/// Read through `&self` (cells inside), so the line's write timeout and the
/// firmware's poll can share it.
pub struct GptClock {
    gpt: gpt::Gpt,
    last: Cell<u32>,
    high: Cell<u64>,
}

impl GptClock {
    /// Start `gpt` free-running on PERCLK (1 MHz on this board).
    pub fn new(mut gpt: gpt::Gpt) -> Self {
        gpt.disable();
        gpt.set_clock_source(gpt::ClockSource::PeripheralClock);
        gpt.set_divider(1);
        gpt.set_mode(gpt::Mode::FreeRunning);
        gpt.set_reset_on_enable(true);
        gpt.enable();
        Self {
            gpt,
            last: Cell::new(0),
            high: Cell::new(0),
        }
    }

    /// Microseconds since the clock started.
    pub fn now(&self) -> u64 {
        let c = self.gpt.count();
        if c < self.last.get() {
            self.high.set(self.high.get() + (1 << 32));
        }
        self.last.set(c);
        self.high.get() | u64::from(c)
    }
}

impl Clock for &GptClock {
    fn now_us(&mut self) -> u64 {
        self.now()
    }
}

/// The USB CDC line: the device stack, the serial class and a clock to bound waits.
pub struct UsbLine<'a> {
    /// The USB device stack.
    pub dev: usb_device::device::UsbDevice<'a, bsp::usbd::BusAdapter>,
    /// The CDC-ACM class.
    pub class: usbd_serial::SerialPort<'a, bsp::usbd::BusAdapter>,
    /// The firmware's clock (writes wait at most `max_wait_us` on it).
    pub clock: &'a GptClock,
}

impl UsbLine<'_> {
    fn poll(&mut self) {
        self.dev.poll(&mut [&mut self.class]);
    }
}

impl Serial for UsbLine<'_> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        self.poll();
        self.class.read(buf).unwrap_or(0)
    }

    fn write(&mut self, bytes: &[u8], max_wait_us: u32) -> usize {
        let start = self.clock.now();
        let mut sent = 0;
        while sent < bytes.len() {
            self.poll();
            match self.class.write(&bytes[sent..]) {
                Ok(n) => sent += n,
                Err(usb_device::UsbError::WouldBlock) => {}
                Err(_) => break,
            }
            if self.clock.now() - start >= u64::from(max_wait_us) {
                break;
            }
        }
        let _ = self.class.flush();
        sent
    }

    fn dtr(&mut self) -> bool {
        self.poll();
        self.dev.state() == usb_device::device::UsbDeviceState::Configured && self.class.dtr()
    }
}

/// RTWDOG: reset the chip if the main loop stops feeding it for `timeout_ms`.
pub struct Watchdog {
    wdog: ral::rtwdog::RTWDOG,
}

impl Watchdog {
    /// Unlock, configure on the 32 kHz LPO clock and start.
    pub fn start(timeout_ms: u32) -> Self {
        // SAFETY: the BSP does not hand out the RTWDOG; this is its only user.
        let wdog = unsafe { ral::rtwdog::RTWDOG::instance() };
        cortex_m::interrupt::free(|_| {
            // Unlock, then reconfigure within 255 bus clocks.
            ral::write_reg!(ral::rtwdog, wdog, CNT, 0xD928_C520);
            ral::write_reg!(ral::rtwdog, wdog, TOVAL, timeout_ms.saturating_mul(32));
            ral::write_reg!(ral::rtwdog, wdog, CS, EN: 1, CLK: 1, UPDATE: 1, CMD32EN: 1, WAIT: 1);
        });
        Self { wdog }
    }

    /// Refresh the counter.
    pub fn feed(&mut self) {
        ral::write_reg!(ral::rtwdog, self.wdog, CNT, 0xB480_A602);
    }
}
