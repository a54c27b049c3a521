/*
 * control.c: the control interrupt and the break interrupt.
 *
 * ADC_IRQHandler runs once per PWM period when the triple injected sequence started by
 * TIM1 TRGO has completed. It is a thin shell around the generated ctrl_step(): read the
 * ten injected data registers and the operator inputs (the enable pin ORed with
 * fw_link_enable; fw_reset_request = the fault acknowledge), step, write CCR1..3 (active
 * at the next update), gate the outputs with MOE, keep the backup record of the fault
 * word (backup.c), refresh the watchdog, and time itself with the DWT cycle counter.
 * When the step asks for it (out.observe, every ls.decimation periods for the adaptive
 * PLLs), pend PendSV: the observer task ctrl_observe runs there, below this interrupt.
 *
 * MOE and the first period: CCR1..3 are preloaded, so the values written by an ISR only
 * become active at the next update. Setting MOE in the ISR that first sees the enabled
 * output would switch the bridge on for the rest of that period with the compare values
 * still active then (ARR/2 from tim1_setup, or the last ones before a stop: a wrong
 * voltage, a current step). So MOE is set from the second enabled ISR on, after the
 * update has loaded the first modulated compare values (moe_armed).
 *
 * TIM1_BRK_TIM9_IRQHandler: BKIN (TLC372 overcurrent) has already cleared MOE in hardware,
 * asynchronously. The handler only latches the event for the next ctrl_step input.
 */
#include "board_config.h"
#include "firmware.h"
#include "pllc_controller.h"
#include "pllc_params.h"
#include "stm32f407_regs.h"

#if BOARD_CONFIG_VERSION != 3
#error "board_config.h was generated for another firmware version: regenerate it"
#endif
/* ctrl_step scales its compare values to PLLC_ARR; TIM1 counts to PWM_ARR. They must be
 * the same number, or every duty cycle is wrong (the clamp below would hide it). */
#if PLLC_ARR != PWM_ARR
#error "pllc_params.h (PLLC_ARR) and board_config.h (PWM_ARR) disagree on the PWM period"
#endif

#define PRIO_BREAK    0x00u  /* highest: the break handler may preempt the control ISR */
#define PRIO_CONTROL  0x10u
#define PRIO_OBSERVER 0x80u  /* the observer task (PendSV): below control, above the link (0xC0) */

/* Controller state and I/O in CCM RAM (data only, no DMA touches them). */
#define CCM __attribute__((section(".ccmbss")))
static ctrl_state_t ctrl_state CCM;
static ctrl_input_t ctrl_in CCM;
ctrl_output_t fw_ctrl_out CCM;  /* global: readable with a debugger */

volatile fw_telemetry_t fw_telemetry;
volatile uint32_t fw_reset_request;
volatile uint32_t fw_link_enable;
static volatile uint32_t break_latched;
static volatile uint32_t obs_busy;       /* the observer task has been pended and has not finished */
static uint32_t moe_armed;       /* the last ISR wanted the outputs on: its CCRs are active now */
uint32_t fw_bkp_fault;           /* the fault word the backup record holds (backup.c keeps it) */

#define ENABLE_PORT GPIO_PORT_BASE(BOARD_ENABLE_PORT)

void control_init(void)
{
    ctrl_init(&ctrl_state);                                  /* READY: nothing runs without an enable */
    const uint32_t latch = backup_boot();                    /* recorded trip, watchdog reset */
    if (latch != 0u) {
        ctrl_latch(&ctrl_state, latch);                      /* FAULT until an acknowledge */
    }
    NVIC_IPR(TIM1_BRK_TIM9_IRQn) = PRIO_BREAK;               /* break above control */
    NVIC_IPR(ADC_IRQn) = PRIO_CONTROL;                       /* control ISR priority */
    SCB_SHPR3 = (SCB_SHPR3 & ~(0xFFu << SCB_SHPR3_PRI_14_SHIFT)) |
                (PRIO_OBSERVER << SCB_SHPR3_PRI_14_SHIFT);    /* the observer task's priority */
    NVIC_ISER(TIM1_BRK_TIM9_IRQn / 32u) = 1u << (TIM1_BRK_TIM9_IRQn % 32u); /* enable break IRQ */
    NVIC_ISER(ADC_IRQn / 32u) = 1u << (ADC_IRQn % 32u);      /* enable ADC IRQ */
}

void control_set_reference(int32_t id_ref, int32_t iq_ref, uint32_t phi_ref)
{
    /* BASEPRI at the control interrupt's priority masks it (and the link's) for three
     * stores; the break interrupt (priority 0) stays live. The control ISR is delayed by
     * at most these few instructions and takes the three references together. */
    uint32_t old;
    __asm__ volatile ("mrs %0, basepri" : "=r"(old));
    __asm__ volatile ("msr basepri, %0" :: "r"(PRIO_CONTROL) : "memory");
    ctrl_set_reference(&ctrl_state, id_ref, iq_ref, phi_ref);
    __asm__ volatile ("msr basepri, %0" :: "r"(old) : "memory");
}

/* After an operator reset: clear BIF and re-arm the break interrupt, unless BKIN is still
 * active (BIF cannot be cleared then). Interrupts off so that a break arriving meanwhile
 * cannot be lost between the test and the re-arm. */
static void break_rearm(void)
{
    __asm__ volatile ("cpsid i" ::: "memory");
    TIM_SR(TIM1_BASE) = ~TIM_SR_BIF;               /* rc_w0: clear BIF only */
    if ((TIM_SR(TIM1_BASE) & TIM_SR_BIF) == 0u) {
        break_latched = 0u;
        TIM_DIER(TIM1_BASE) |= TIM_DIER_BIE;       /* break interrupt on again */
    }
    __asm__ volatile ("cpsie i" ::: "memory");
}

static uint32_t input_flags(void)
{
    /* bit 0: the pin at its active level, or the link's enable (branch-free: a few instructions) */
    const uint32_t on = ((GPIO_IDR(ENABLE_PORT) >> BOARD_ENABLE_PIN) ^ (BOARD_ENABLE_ACTIVE_HIGH ^ 1u)) |
                        fw_link_enable;
    uint32_t flags = (on & 1u) * CTRL_IN_ENABLE;
    if (fw_reset_request != 0u) {
        fw_reset_request = 0u;
        flags |= CTRL_IN_RESET;
        /* re-arm the break only once the step has seen it (FAULT): an acknowledge in the
         * period of a fresh break must not clear the latch before the step trips on it */
        if (fw_ctrl_out.state == CTRL_STATE_FAULT) {
            break_rearm();
        }
    }
    if (break_latched != 0u || (TIM_SR(TIM1_BASE) & TIM_SR_BIF) != 0u) {
        flags |= CTRL_IN_BREAK;
    }
    if (obs_busy != 0u) {
        flags |= CTRL_IN_OBS_LATE;                 /* ctrl_step trips if its result is due now */
    }
    return flags;
}

/* one phase: ADC1, ADC2, ADC3 carry phases a, b, c (written out: constant addresses, no table) */
#define READ_PHASE(k, base) do { \
        in->i_abc[k] = (uint16_t)ADC_JDR((base), ADC_RANK_I); \
        in->ig_abc[k] = (uint16_t)ADC_JDR((base), ADC_RANK_IG); \
        in->v_abc[k] = (uint16_t)ADC_JDR((base), ADC_RANK_V); \
    } while (0)
/* JDR4 of ADC2 and ADC3 (their rank 3 converted again, for the sequence length) is not read */

static void read_inputs(ctrl_input_t *in)
{
    READ_PHASE(0, ADC1_BASE);
    READ_PHASE(1, ADC2_BASE);
    READ_PHASE(2, ADC3_BASE);
    in->vdc = (uint16_t)ADC_JDR(ADC1_BASE, ADC_RANK_VDC);
    in->flags = input_flags();
}

static void write_outputs(const ctrl_output_t *out)
{
    /* ctrl_step clamps its compare values to [0, PLLC_ARR] = [0, PWM_ARR] (checked above;
     * the SIL fuzz over every input code tests the clamp): written as they are */
    TIM_CCR1(TIM1_BASE) = out->ccr[0];             /* phase a, active at the next update */
    TIM_CCR2(TIM1_BASE) = out->ccr[1];             /* phase b */
    TIM_CCR3(TIM1_BASE) = out->ccr[2];             /* phase c */
    /* A trip (fault word or a break) keeps the outputs off whatever enable says. Test and
     * write with interrupts off: a short BKIN pulse arriving in between must not see its
     * hardware MOE clear undone before the break handler has latched it. */
    __asm__ volatile ("cpsid i" ::: "memory");
    const uint32_t want = out->enable != 0u && out->fault == 0u && break_latched == 0u &&
                          (TIM_SR(TIM1_BASE) & TIM_SR_BIF) == 0u;
    if (want && moe_armed != 0u) {
        TIM_BDTR(TIM1_BASE) |= TIM_BDTR_MOE;       /* outputs on (refused while BKIN is active) */
    } else {
        TIM_BDTR(TIM1_BASE) &= ~TIM_BDTR_MOE;      /* outputs to the idle level (OSSI = 1) */
    }
    __asm__ volatile ("cpsie i" ::: "memory");
    moe_armed = want;                              /* the next ISR: these CCRs are active */
}

void ADC_IRQHandler(void)
{
    const uint32_t t0 = DWT_CYCCNT;
    if ((ADC_SR(ADC1_BASE) & ADC_SR_JEOC) == 0u) {
        return;                                    /* only ADC1's JEOC is enabled */
    }
    ADC_SR(ADC1_BASE) = ~(ADC_SR_JEOC | ADC_SR_JSTRT);  /* rc_w0: clear JEOC and JSTRT */

    read_inputs(&ctrl_in);
    ctrl_step(&ctrl_state, &ctrl_in, &fw_ctrl_out);
    write_outputs(&fw_ctrl_out);
    if (fw_ctrl_out.observe != 0u) {
        obs_busy = 1u;
        SCB_ICSR = SCB_ICSR_PENDSVSET;             /* the observer task runs when this ISR ends */
    }
    if (fw_ctrl_out.fault != fw_bkp_fault) {
        backup_fault_changed(fw_ctrl_out.fault);   /* a trip or an acknowledge: the record follows */
    }
    IWDG_KR = IWDG_KR_KEY_RELOAD;                  /* refresh the watchdog */

    if ((ADC_SR(ADC1_BASE) & ADC_SR_JEOC) != 0u) {
        fw_telemetry.isr_overruns++;               /* the next sequence is already done */
    }
    const uint32_t dt = DWT_CYCCNT - t0;
    fw_telemetry.isr_cycles = dt;
    /* cppcheck 2.10 sometimes takes the two reads of the volatile DWT_CYCCNT for one value
     * (dt = 0) and then calls this test "unsigned less than zero": a false positive. */
    /* cppcheck-suppress unsignedLessThanZero */
    if (dt > fw_telemetry.isr_cycles_max) {
        fw_telemetry.isr_cycles_max = dt;
    }
    fw_telemetry.isr_count++;
}

/* The observer task: the request the last due ctrl_step wrote, run below the control
 * interrupt (which preempts it) and above the link. ctrl_step reads its result in the
 * next due period; if it has not finished by then, CTRL_IN_OBS_LATE trips the converter. */
void PendSV_Handler(void)
{
    const uint32_t t0 = DWT_CYCCNT;
    ctrl_observe(&ctrl_state);
    obs_busy = 0u;
    const uint32_t dt = DWT_CYCCNT - t0;
    fw_telemetry.obs_cycles = dt;
    /* cppcheck-suppress unsignedLessThanZero */
    if (dt > fw_telemetry.obs_cycles_max) {
        fw_telemetry.obs_cycles_max = dt;
    }
}

void TIM1_BRK_TIM9_IRQHandler(void)
{
    if ((TIM_SR(TIM1_BASE) & TIM_SR_BIF) == 0u) {
        return;                                    /* TIM9 shares the vector; not used */
    }
    TIM_SR(TIM1_BASE) = ~TIM_SR_BIF;               /* rc_w0: clear BIF (stays set while BKIN is active) */
    /* BKIN is level-sensitive: mask the interrupt until the operator reset, or it would
     * fire continuously while the fault persists. */
    TIM_DIER(TIM1_BASE) &= ~TIM_DIER_BIE;          /* break interrupt off */
    break_latched = 1u;
    fw_telemetry.break_count++;
}
