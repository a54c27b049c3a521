/*
 * link.c: the operator link's command handler, in the main loop (link_service), never in
 * an interrupt. Frames (pllc_link.c, generated from pll_codegen/link_schema.py) come from
 * the USART's receive ring (link_uart.c); every command is answered by a result frame,
 * accepted or refused with a reason; info and status then send their reply.
 *
 * Hand-over to the control ISR:
 *  - references: set_power computes i*, phi_ref by the power flow on the target
 *    (pllc_refs.c, single precision) and hands them over in control_set_reference, a
 *    critical section that masks the control interrupt for three stores: the ISR sees
 *    the old references or the new ones, never a mix, and takes them at its next period.
 *  - enable and acknowledge: fw_link_enable (a level) and fw_reset_request (a request the
 *    ISR clears), single words.
 *  - telemetry: a copy of fw_ctrl_out between two reads of fw_telemetry.isr_count (the
 *    ISR counts after it has written its output): equal counts, a consistent copy.
 *
 * A ramp (set_power with ramp_w_s > 0) moves the set point here, every millisecond. The
 * set point at boot is the build's (reference.p_ref_w and the Q that holds the PCC voltage at
 * reference.v_ref_v_ll_rms: the references ctrl_init loads).
 */
#include <string.h>

#include "board_config.h"
#include "firmware.h"
#include "pllc_controller.h"
#include "pllc_link.h"
#include "pllc_refs.h"

#define BARRIER() __asm__ volatile ("" ::: "memory")
#define RAMP_TICKS (PLLC_LINK_F_PWM_HZ / 1000u)           /* control periods per ramp step */

extern ctrl_output_t fw_ctrl_out;  /* control.c: the control step's last output */

static pllc_link_rx_t rx;
volatile fw_link_t fw_link;

static struct {
    float p, q;                 /* the set point in force [W, var] */
    float p_to, q_to;           /* the ramp's target */
    float dp, dq;               /* its step per RAMP_TICKS along the straight line [W, var] */
    uint32_t left;              /* steps left; 0: no ramp */
    uint32_t next;              /* isr_count of its next step */
} sp = {PLLC_REFS_P_INIT_W, PLLC_REFS_Q_INIT_VAR, PLLC_REFS_P_INIT_W, PLLC_REFS_Q_INIT_VAR, 0.0f, 0.0f, 0u, 0u};

static struct {
    uint16_t decimation;        /* 0: off */
    uint32_t next;              /* isr_count of the next sample */
} stream;

/* fw_ctrl_out as the ISR last wrote it, and the period count at that moment */
static uint32_t snapshot(ctrl_output_t *o)
{
    uint32_t c0, c1;
    do {
        c0 = fw_telemetry.isr_count;
        BARRIER();
        memcpy(o, &fw_ctrl_out, sizeof *o);
        BARRIER();
        c1 = fw_telemetry.isr_count;
    } while (c0 != c1);
    return c0;
}

static void send(const uint8_t *frame, size_t n)
{
    if (!link_uart_write(frame, (uint32_t)n)) {
        fw_link.tx_dropped++;                          /* the host does not read: answers are lost */
    }
}

static void result(uint8_t seq, uint8_t code, uint8_t res)
{
    uint8_t f[PLLC_LINK_FRAME_MAX];
    const pllc_link_result_t m = {code, res};
    send(f, pllc_link_encode_result(seq, &m, f));
    if (res != PLLC_LINK_RESULT_OK) {
        fw_link.refused++;
    }
}

/* the set point (p, q) now: the references of its steady state to the controller */
static int apply(float p, float q)
{
    pllc_refs_t r;
    const int e = pllc_power_refs(p, q, &r);
    if (e != 0) {
        return e;
    }
    control_set_reference(r.id_ref, r.iq_ref, r.phi_ref);
    sp.p = p;
    sp.q = q;
    return 0;
}

/* A ramp moves the set point along the straight line to its target, the larger of |dP| [W]
 * and |dQ| [var] at the rate asked, one step every millisecond; its last step lands on the
 * target exactly. A point on the way without a steady state (the feasible P-Q region need
 * not be convex) stops the ramp there, counted in fw_link.ramp_errors. */
static void ramp(uint32_t count)
{
    if (sp.left == 0u || (int32_t)(count - sp.next) < 0) {
        return;
    }
    sp.next = count + RAMP_TICKS;
    sp.left--;
    const float p = sp.left == 0u ? sp.p_to : sp.p + sp.dp;
    const float q = sp.left == 0u ? sp.q_to : sp.q + sp.dq;
    if (apply(p, q) != 0) {
        sp.left = 0u;
        fw_link.ramp_errors++;
    }
}

static uint8_t set_power(const pllc_link_set_power_t *c, uint32_t count)
{
    const float p = (float)c->p_w, q = (float)c->q_var;
    pllc_refs_t r;
    if (pllc_power_refs(p, q, &r) != 0) {
        return PLLC_LINK_RESULT_OUT_OF_RANGE;           /* beyond a limit, or no steady state */
    }
    const float step = (float)c->ramp_w_s * ((float)RAMP_TICKS / (float)PLLC_LINK_F_PWM_HZ);
    const float dp = p - sp.p, dq = q - sp.q;
    const float span = (dp < 0.0f ? -dp : dp) > (dq < 0.0f ? -dq : dq) ? (dp < 0.0f ? -dp : dp)
                                                                       : (dq < 0.0f ? -dq : dq);
    if (c->ramp_w_s == 0u || span <= step) {
        sp.left = 0u;
        (void)apply(p, q);                             /* a step: the next period takes it */
        return PLLC_LINK_RESULT_OK;
    }
    /* span / step < 2^32 / 1000 / 30: P, Q and the rate are int32 and uint32 */
    const uint32_t n = (uint32_t)(span / step) + 1u;
    sp.p_to = p;
    sp.q_to = q;
    sp.dp = dp / (float)n;
    sp.dq = dq / (float)n;
    sp.left = n;
    sp.next = count;
    return PLLC_LINK_RESULT_OK;
}

static void fill_estimates(const ctrl_output_t *o, int32_t *f_hat, int32_t *vg_hat, int32_t *e_phi,
                           int32_t *id, int32_t *iq, int32_t *id_ref, int32_t *iq_ref, int32_t *vdc)
{
    *f_hat = o->telemetry[CTRL_TEL_F_HAT];
    *vg_hat = o->telemetry[CTRL_TEL_VG_HAT];
    *e_phi = o->telemetry[CTRL_TEL_E_PHI];
    *id = o->telemetry[CTRL_TEL_ID];
    *iq = o->telemetry[CTRL_TEL_IQ];
    *id_ref = o->telemetry[CTRL_TEL_ID_REF];
    *iq_ref = o->telemetry[CTRL_TEL_IQ_REF];
    *vdc = o->telemetry[CTRL_TEL_VDC];
}

static void status(uint8_t seq)
{
    ctrl_output_t o;
    pllc_link_status_reply_t m;
    uint8_t f[PLLC_LINK_FRAME_MAX];
    m.isr_count = snapshot(&o);
    m.state = o.state;
    m.fault = o.fault;
    m.reset_cause = fw_reset_cause;
    fill_estimates(&o, &m.f_hat, &m.vg_hat, &m.e_phi, &m.id, &m.iq, &m.id_ref, &m.iq_ref, &m.vdc);
    m.p_ref_w = (int32_t)(sp.p + (sp.p >= 0.0f ? 0.5f : -0.5f));   /* rounded to whole W and var */
    m.q_ref_var = (int32_t)(sp.q + (sp.q >= 0.0f ? 0.5f : -0.5f));
    m.sync_tries = (uint16_t)o.telemetry[CTRL_TEL_SYNC_TRIES];
    m.bad_frames = (uint16_t)rx.bad_frames;
    send(f, pllc_link_encode_status_reply(seq, &m, f));
}

static void impedance(uint8_t seq)
{
    ctrl_output_t o;
    pllc_link_impedance_reply_t m;
    uint8_t f[PLLC_LINK_FRAME_MAX];
    (void)snapshot(&o);
    m.zg_state = (uint8_t)o.telemetry[CTRL_TEL_ZG_STATE];
    m.rg_hat = o.telemetry[CTRL_TEL_RG_HAT];
    m.lg_hat = o.telemetry[CTRL_TEL_LG_HAT];
    send(f, pllc_link_encode_impedance_reply(seq, &m, f));
}

static void info(uint8_t seq)
{
    uint8_t f[PLLC_LINK_FRAME_MAX];
    const pllc_link_info_reply_t m = {PLLC_LINK_FW_VERSION, PLLC_LINK_VERSION, PLLC_LINK_CONFIG_DIGEST,
                                      PLLC_LINK_BUILD, PLLC_LINK_F_PWM_HZ};
    send(f, pllc_link_encode_info_reply(seq, &m, f));
}

static void command(const pllc_link_cmd_t *c, uint32_t count, uint8_t state)
{
    uint8_t res = PLLC_LINK_RESULT_OK;
    switch (c->code) {
    case PLLC_LINK_INFO:
    case PLLC_LINK_STATUS:
    case PLLC_LINK_IMPEDANCE:
        break;
    case PLLC_LINK_ENABLE:
        if (state == CTRL_STATE_FAULT || fw_ctrl_out.state == CTRL_STATE_FAULT) {   /* also a trip since the pass began */
            res = PLLC_LINK_RESULT_WRONG_STATE;         /* acknowledge first */
        } else {
            fw_link_enable = 1u;
        }
        break;
    case PLLC_LINK_DISABLE:
        fw_link_enable = 0u;
        break;
    case PLLC_LINK_SET_POWER:
        res = set_power(&c->u.set_power, count);
        break;
    case PLLC_LINK_ACK:
        fw_link_enable = 0u;                           /* an acknowledge never restarts: enable again after it */
        fw_reset_request = 1u;                         /* the next control period takes it */
        break;
    case PLLC_LINK_STREAM:
        stream.decimation = c->u.stream.decimation;
        stream.next = count;
        break;
    default:
        res = PLLC_LINK_RESULT_UNKNOWN;                 /* a code of the schema this handler lacks */
        break;
    }
    result(c->seq, c->code, res);
    if (res == PLLC_LINK_RESULT_OK && c->code == PLLC_LINK_INFO) {
        info(c->seq);
    } else if (res == PLLC_LINK_RESULT_OK && c->code == PLLC_LINK_STATUS) {
        status(c->seq);
    } else if (res == PLLC_LINK_RESULT_OK && c->code == PLLC_LINK_IMPEDANCE) {
        impedance(c->seq);
    }
}

static void sample(void)
{
    ctrl_output_t o;
    pllc_link_sample_t m;
    uint8_t f[PLLC_LINK_FRAME_MAX];
    /* room kept for an answer (a result and a status or info reply): a stream faster than
     * the line loses samples, never answers */
    if (link_uart_tx_free() < 3u * PLLC_LINK_FRAME_MAX) {
        fw_link.samples_lost++;                        /* the link is full: the index shows the gap */
        stream.next += stream.decimation;
        return;
    }
    m.index = snapshot(&o);
    stream.next = m.index + stream.decimation;
    m.state = o.state;
    m.fault = o.fault;
    fill_estimates(&o, &m.f_hat, &m.vg_hat, &m.e_phi, &m.id, &m.iq, &m.id_ref, &m.iq_ref, &m.vdc);
    send(f, pllc_link_encode_sample(0u, &m, f));
}

void link_init(void)
{
    pllc_link_rx_init(&rx);
    link_uart_setup();
}

void link_service(void)
{
    uint8_t buf[32];
    const uint32_t count = fw_telemetry.isr_count;
    const uint8_t state = fw_ctrl_out.state;
    if (state == CTRL_STATE_FAULT) {
        fw_link_enable = 0u;            /* a trip drops the link's enable: after the acknowledge, enable again */
    }
    uint32_t n;
    while ((n = link_uart_read(buf, sizeof buf)) != 0u) {
        for (uint32_t k = 0u; k < n; k++) {
            pllc_link_cmd_t c;
            const uint32_t bad = rx.bad_frames;
            if (pllc_link_rx_byte(&rx, buf[k], &c)) {
                command(&c, count, state);
            } else if (rx.bad_frames != bad && rx.last_result != PLLC_LINK_DROPPED) {
                result(rx.last_seq, rx.last_code, rx.last_result);  /* a good CRC: refuse it by name */
            }
        }
    }
    fw_link.frames = rx.frames;
    fw_link.bad_frames = rx.bad_frames;
    ramp(count);
    if (stream.decimation != 0u && (int32_t)(count - stream.next) >= 0) {
        sample();
    }
}
