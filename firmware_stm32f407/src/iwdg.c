/*
 * iwdg.c: independent watchdog, refreshed by the control ISR once per period.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

void iwdg_setup(void)
{
    /* Start first: it forces the LSI on, and PR/RLR only update in the LSI domain. */
    IWDG_KR = IWDG_KR_KEY_START;    /* start (cannot be stopped until reset); LSI on */
    IWDG_KR = IWDG_KR_KEY_UNLOCK;   /* write access to PR and RLR */
    IWDG_PR = IWDG_PR_VALUE;        /* LSI prescaler */
    IWDG_RLR = IWDG_RLR_VALUE;      /* reload value: timeout in board_config.h */
    while ((IWDG_SR & (IWDG_SR_PVU | IWDG_SR_RVU)) != 0u) {
    }
    IWDG_KR = IWDG_KR_KEY_RELOAD;   /* first refresh with the new values */
}
