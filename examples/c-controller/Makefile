CC ?= cc
CFLAGS ?= -std=c11 -O2 -Wall -Wextra

lcc: lcc.c
	$(CC) $(CFLAGS) -o $@ lcc.c -lm

clean:
	rm -f lcc

.PHONY: clean
