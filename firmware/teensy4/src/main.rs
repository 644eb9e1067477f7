//! The arm's Teensy 4.0 firmware: `arm_firmware`'s logic on the i.MX RT1062.
//!
//! ```text
//!  boot: clocks (BSP) → motors off → ENC/XBAR, FlexPWM, ADC, GPT, USB → watchdog
//!  loop: feed watchdog → Firmware::poll(GptClock, UsbLine) → LED = session streaming
//!  panic: drivers' enable low, PWM outputs off, S.O.S. on the LED until the watchdog resets
//! ```
//!
//! Every protocol rule is in `arm_firmware` (shared with the simulator);
//! this file is wiring. Pins: see `README.md` and the constants below.
#![no_std]
#![no_main]

mod hw;

use arm_firmware::{Firmware, Timing};
use bsp::board;
use bsp::hal::{adc, flexpwm};
use bsp::ral;
use bsp::usbd::{BusAdapter, EndpointMemory, EndpointState, Speed};
use teensy4_bsp as bsp;
use usb_device::bus::UsbBusAllocator;
use usb_device::device::{StringDescriptors, UsbDeviceBuilder, UsbVidPid};

/// PJRC's Teensyduino serial VID/PID, so udev's `/dev/serial/by-id/usb-Teensyduino_…` link appears.
const VID_PID: UsbVidPid = UsbVidPid(0x16C0, 0x0483);

/// Main-loop stall after which the chip resets (the loop runs every few µs; a write waits ≤ 2 ms).
const WATCHDOG_MS: u32 = 100;

/// XBAR1 inputs of the encoder pads (XBAR1_INOUTnn) and the ENC phase outputs they feed.
const XBAR_ENC: [(u8, hw::XbarOutput); 6] = [
    (6, xbar_out(66)),  // pin 2  GPIO_EMC_04 → ENC1 PHASE A
    (7, xbar_out(67)),  // pin 3  GPIO_EMC_05 → ENC1 PHASE B
    (8, xbar_out(71)),  // pin 4  GPIO_EMC_06 → ENC2 PHASE A
    (9, xbar_out(72)),  // pin 33 GPIO_EMC_07 → ENC2 PHASE B
    (15, xbar_out(76)), // pin 7  GPIO_B1_01  → ENC3 PHASE A
    (14, xbar_out(77)), // pin 8  GPIO_B1_00  → ENC3 PHASE B
];

/// An XBAR1 output of the table above; one without a select field fails the build.
const fn xbar_out(n: u8) -> hw::XbarOutput {
    match hw::XbarOutput::new(n) {
        Some(o) => o,
        None => panic!("no such XBAR1 output"),
    }
}

/// Bit of pin 20 (GPIO_AD_B1_10, the drivers' enable) in GPIO1, for the panic handler.
const ENABLE_BIT: u32 = 1 << 26;

#[bsp::rt::entry]
fn main() -> ! {
    let board::Resources {
        pins,
        mut gpio1,
        mut gpio2,
        usb,
        gpt1,
        adc1,
        flexpwm2,
        flexpwm4,
        ccm,
        ..
    } = board::t40(board::instances());

    // Motors off before anything else can move them: enable low, then the PWM.
    // The pins' GPIO ports are fixed by the chip; a mismatch is a bug in this file, caught at first boot.
    let enable = gpio1
        .output(pins.p20)
        .unwrap_or_else(|_| panic!("pin 20 is not on GPIO1"));
    enable.clear();
    let dir = [
        gpio2
            .output(pins.p10)
            .unwrap_or_else(|_| panic!("pin 10 is not on GPIO2")),
        gpio2
            .output(pins.p11)
            .unwrap_or_else(|_| panic!("pin 11 is not on GPIO2")),
        gpio2
            .output(pins.p12)
            .unwrap_or_else(|_| panic!("pin 12 is not on GPIO2")),
    ];
    let mut pins_pwm = (pins.p6, pins.p9, pins.p22);
    bsp::hal::iomuxc::flexpwm::prepare(&mut pins_pwm.0);
    bsp::hal::iomuxc::flexpwm::prepare(&mut pins_pwm.1);
    bsp::hal::iomuxc::flexpwm::prepare(&mut pins_pwm.2);
    let mut pwm2 = flexpwm2;
    let mut pwm4 = flexpwm4;
    hw::setup_pwm(
        &mut pwm2,
        flexpwm::SM::SM2,
        &[flexpwm::Channel::A, flexpwm::Channel::B],
    );
    hw::setup_pwm(&mut pwm4, flexpwm::SM::SM0, &[flexpwm::Channel::A]);

    // Encoders: clocks on, pads to their XBAR function, XBAR to ENC, ENC to quadrature.
    ral::modify_reg!(ral::ccm, ccm, CCGR2, CG11: 0b11);
    ral::modify_reg!(ral::ccm, ccm, CCGR4, CG12: 0b11, CG13: 0b11, CG14: 0b11);
    let mut enc_pads = (pins.p2, pins.p3, pins.p4, pins.p33, pins.p7, pins.p8);
    let pull_up = bsp::hal::iomuxc::Config::zero()
        .set_hysteresis(bsp::hal::iomuxc::Hysteresis::Enabled)
        .set_pull_keeper(Some(bsp::hal::iomuxc::PullKeeper::Pullup100k));
    bsp::hal::iomuxc::alternate(&mut enc_pads.0, 3);
    bsp::hal::iomuxc::alternate(&mut enc_pads.1, 3);
    bsp::hal::iomuxc::alternate(&mut enc_pads.2, 3);
    bsp::hal::iomuxc::alternate(&mut enc_pads.3, 3);
    bsp::hal::iomuxc::alternate(&mut enc_pads.4, 1);
    bsp::hal::iomuxc::alternate(&mut enc_pads.5, 1);
    bsp::hal::iomuxc::configure(&mut enc_pads.0, pull_up);
    bsp::hal::iomuxc::configure(&mut enc_pads.1, pull_up);
    bsp::hal::iomuxc::configure(&mut enc_pads.2, pull_up);
    bsp::hal::iomuxc::configure(&mut enc_pads.3, pull_up);
    bsp::hal::iomuxc::configure(&mut enc_pads.4, pull_up);
    bsp::hal::iomuxc::configure(&mut enc_pads.5, pull_up);
    {
        // SAFETY: the BSP consumed IOMUXC into pads and IOMUXC_GPR is ours;
        // these daisy and direction registers belong to no pad object.
        let iomuxc = unsafe { ral::iomuxc::IOMUXC::instance() };
        use ral::iomuxc::{
            XBAR1_IN06_SELECT_INPUT as IN06, XBAR1_IN07_SELECT_INPUT as IN07,
            XBAR1_IN08_SELECT_INPUT as IN08, XBAR1_IN09_SELECT_INPUT as IN09,
            XBAR1_IN14_SELECT_INPUT as IN14, XBAR1_IN15_SELECT_INPUT as IN15,
        };
        ral::write_reg!(
            ral::iomuxc,
            iomuxc,
            XBAR1_IN06_SELECT_INPUT,
            IN06::DAISY::RW::GPIO_EMC_04_ALT3
        );
        ral::write_reg!(
            ral::iomuxc,
            iomuxc,
            XBAR1_IN07_SELECT_INPUT,
            IN07::DAISY::RW::GPIO_EMC_05_ALT3
        );
        ral::write_reg!(
            ral::iomuxc,
            iomuxc,
            XBAR1_IN08_SELECT_INPUT,
            IN08::DAISY::RW::GPIO_EMC_06_ALT3
        );
        ral::write_reg!(
            ral::iomuxc,
            iomuxc,
            XBAR1_IN09_SELECT_INPUT,
            IN09::DAISY::RW::GPIO_EMC_07_ALT3
        );
        ral::write_reg!(
            ral::iomuxc,
            iomuxc,
            XBAR1_IN14_SELECT_INPUT,
            IN14::DAISY::RW::GPIO_B1_00_ALT1
        );
        ral::write_reg!(
            ral::iomuxc,
            iomuxc,
            XBAR1_IN15_SELECT_INPUT,
            IN15::DAISY::RW::GPIO_B1_01_ALT1
        );
        // INOUT06..09, 14, 15 as inputs (GPR6 XBAR_DIR_SEL bits: 0 = input).
        let gpr = unsafe { ral::iomuxc_gpr::IOMUXC_GPR::instance() };
        ral::modify_reg!(ral::iomuxc_gpr, gpr, GPR6,
            IOMUXC_XBAR_DIR_SEL_6: 0, IOMUXC_XBAR_DIR_SEL_7: 0, IOMUXC_XBAR_DIR_SEL_8: 0,
            IOMUXC_XBAR_DIR_SEL_9: 0, IOMUXC_XBAR_DIR_SEL_14: 0, IOMUXC_XBAR_DIR_SEL_15: 0);
    }
    for (input, output) in XBAR_ENC {
        hw::xbar_connect(input, output);
    }
    // SAFETY: the BSP does not hand out the ENC modules; these are their only users.
    let (enc1, enc2, enc3) = unsafe {
        (
            ral::enc::ENC1::instance(),
            ral::enc::ENC2::instance(),
            ral::enc::ENC3::instance(),
        )
    };
    hw::setup_enc(&enc1);
    hw::setup_enc(&enc2);
    hw::setup_enc(&enc3);

    // Grip: A0 on ADC1, 10 bits as the protocol carries.
    let mut adc1 = adc1;
    adc1.set_resolution(adc::ResolutionBits::Res10);
    adc1.set_averaging(adc::AveragingCount::Avg4);
    adc1.calibrate();
    let grip = adc1
        .input::<_, 1>(pins.p14)
        .unwrap_or_else(|_| panic!("pin 14 is not on ADC1"));

    let board = hw::Board {
        pwms: hw::Pwms { pwm2, pwm4 },
        dir,
        enable,
        adc: adc1,
        grip,
        enc1,
        enc2,
        enc3,
    };
    let clock = hw::GptClock::new(gpt1);
    let led = board::led(&mut gpio2, pins.p13);

    // USB CDC at full speed: a Sample every ms is 29 kB/s, far below 12 Mbit/s.
    static EP_MEMORY: EndpointMemory<2048> = EndpointMemory::new();
    static EP_STATE: EndpointState = EndpointState::max_endpoints();
    let bus = BusAdapter::with_speed(usb, &EP_MEMORY, &EP_STATE, Speed::LowFull);
    let bus: &'static UsbBusAllocator<BusAdapter> = {
        static mut BUS: Option<UsbBusAllocator<BusAdapter>> = None;
        // SAFETY: written once, here, before anything reads it; main never returns.
        unsafe { (*core::ptr::addr_of_mut!(BUS)).insert(UsbBusAllocator::new(bus)) }
    };
    let class = usbd_serial::SerialPort::new(bus);
    let dev = UsbDeviceBuilder::new(bus, VID_PID)
        .strings(&[StringDescriptors::default()
            .manufacturer("Teensyduino")
            .product("teleop arm")
            .serial_number("arm-1")])
        .unwrap_or_else(|_| panic!("USB string descriptors"))
        .device_class(usbd_serial::USB_CLASS_CDC)
        .build();

    let mut fw = Firmware::new(board, Timing::default(), clock.now());
    let mut wdog = hw::Watchdog::start(WATCHDOG_MS);
    let mut line = hw::UsbLine {
        dev,
        class,
        clock: &clock,
    };
    loop {
        wdog.feed();
        fw.poll(&mut &clock, &mut line);
        if fw.stats().samples_sent > 0 && line.class.dtr() {
            led.set();
        } else {
            led.clear();
        }
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // Motors off first: drivers' enable low, every PWM output disabled.
    // SAFETY: we are the only code still running; plain register writes.
    unsafe {
        let gpio1 = ral::gpio::GPIO1::instance();
        ral::write_reg!(ral::gpio, gpio1, DR_CLEAR, ENABLE_BIT);
        let pwm2 = ral::pwm::PWM2::instance();
        ral::write_reg!(ral::pwm, pwm2, OUTEN, 0);
        let pwm4 = ral::pwm::PWM4::instance();
        ral::write_reg!(ral::pwm, pwm4, OUTEN, 0);
    }
    // Blink S.O.S. until the unfed watchdog resets the chip (motors stay off through the reset).
    teensy4_panic::sos()
}
