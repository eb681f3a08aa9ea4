/* RP2040 with 2 MiB QSPI flash (Raspberry Pi Pico). The boot ROM copies the first
 * 256 bytes of flash (the second-stage bootloader, .boot2) into SRAM and runs it; it sets
 * up execute-in-place for the flash chip, then jumps to the vector table after it. */
MEMORY {
    BOOT2 : ORIGIN = 0x10000000, LENGTH = 0x100
    FLASH : ORIGIN = 0x10000100, LENGTH = 2048K - 0x100
    RAM   : ORIGIN = 0x20000000, LENGTH = 256K
}

SECTIONS {
    /* The boot block must sit exactly at the start of flash, before .text. */
    .boot2 ORIGIN(BOOT2) :
    {
        KEEP(*(.boot2));
    } > BOOT2
} INSERT BEFORE .text;
